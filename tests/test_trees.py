"""Decision-tree actors (SYMPOL's GradTree, D-SDT's soft tree) and tree policy files: forward
passes against plain-numpy references (the straight-through gradient included), the
discretised tree against the hard evaluation, node counting on hand-built trees, each learner
improving on CartPole within a small budget through ``nsac train``, and ``nsac-tree/1`` files
round-tripping through the CLI and the standard-library export."""

import csv
import importlib.util
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from nsac_jax import cli
from nsac_jax.baselines import trees as tree_learners
from nsac_jax.core import trees
from nsac_jax.learning.evaluate import evaluate
from nsac_jax.policies.policy import PolicyFormatError
from nsac_jax.policies.tree_policy import TreePolicy, space_bounds

DEPTH, D, A = 3, 4, 3


def np_entmax15(z):
    """1.5-entmax by bisection on tau (float64): p = max(z/2 - tau, 0)^2 summing to 1."""
    z = np.asarray(z, np.float64) / 2
    lo, hi = z.max(-1, keepdims=True) - 1.0, z.max(-1, keepdims=True)
    for _ in range(200):
        tau = (lo + hi) / 2
        too_big = (np.maximum(z - tau, 0) ** 2).sum(-1, keepdims=True) < 1
        hi, lo = np.where(too_big, tau, hi), np.where(too_big, lo, tau)
    return np.maximum(z - (lo + hi) / 2, 0) ** 2


def np_gradtree(params, obs, frozen=None):
    """Reference GradTree logits [N, A] in float64, node by node over every root-to-leaf path.
    With ``frozen`` (params at which the hard parts are taken), the value of the straight-through
    surrogate: hard(frozen) + soft(params) - soft(frozen), whose derivative is the ST gradient."""
    frozen = params if frozen is None else frozen
    logits, values, leaves = (np.asarray(params[k], np.float64) for k in ("split_logits", "split_values", "leaf_logits"))
    f_logits, f_values = (np.asarray(frozen[k], np.float64) for k in ("split_logits", "split_values"))
    feature = f_logits.argmax(-1)
    select = np.eye(D)[feature] + np_entmax15(logits) - np_entmax15(f_logits)  # [I, d]
    select_f = np.eye(D)[feature] + np_entmax15(f_logits) - np_entmax15(f_logits)
    obs = np.asarray(obs, np.float64)
    out = np.zeros((len(obs), A))
    for n, x in enumerate(obs):
        for leaf in range(2**DEPTH):
            weight, node = 1.0, 0
            for level in range(DEPTH):
                go_right = (leaf >> (DEPTH - 1 - level)) & 1
                t, v = select[node] @ values[node], select[node] @ x
                t0, v0 = select_f[node] @ f_values[node], select_f[node] @ x
                soft = 1 - (t - v) / (1 + abs(t - v)) / 2 - 0.5
                soft0 = 1 - (t0 - v0) / (1 + abs(t0 - v0)) / 2 - 0.5
                hard = float(x[feature[node]] > f_values[node, feature[node]])
                right = hard + soft - soft0
                weight *= right if go_right else 1 - right
                node = 2 * node + 1 + go_right
            out[n] += weight * leaves[leaf]
    return out


def assert_gradient_matches(grads, params, loss, eps=1e-5):
    """Every entry of ``grads`` against central differences of the float64 reference ``loss(params)``."""
    for name in params:
        for index in np.ndindex(*params[name].shape):
            up = {k: np.asarray(v, np.float64).copy() for k, v in params.items()}
            down = {k: v.copy() for k, v in up.items()}
            up[name][index] += eps
            down[name][index] -= eps
            numeric = (loss(up) - loss(down)) / (2 * eps)
            assert abs(float(grads[name][index]) - numeric) < 1e-3 * max(1.0, abs(numeric)), (name, index)


def random_gradtree(seed=0):
    params = trees.init_gradtree(jax.random.key(seed), DEPTH, D, A, scale=1.0)
    return jax.tree.map(lambda p: np.asarray(p, np.float32), params)


def test_entmax15_matches_bisection_and_sums_to_one():
    z = np.random.default_rng(0).normal(size=(6, 5)) * 3
    np.testing.assert_allclose(np.asarray(trees.entmax15(jnp.asarray(z, jnp.float32))), np_entmax15(z), atol=1e-5)


def test_gradtree_forward_and_straight_through_gradient_match_numpy():
    params = random_gradtree()
    obs = np.random.default_rng(1).normal(size=(16, D)).astype(np.float32)
    out = np.asarray(trees.gradtree_logits(params, jnp.asarray(obs)))
    np.testing.assert_allclose(out, np_gradtree(params, obs), atol=1e-5)
    hard = np.asarray(trees.hard_logits(trees.gradtree_hard(params), jnp.asarray(obs)))
    np.testing.assert_allclose(out, hard, atol=1e-5)  # the forward pass is the hard tree
    weights = np.random.default_rng(2).normal(size=(16, A))

    def loss(p):
        return jnp.sum(trees.gradtree_logits(p, jnp.asarray(obs)) * weights)

    assert_gradient_matches(jax.grad(loss)(params), params, lambda p: (np_gradtree(p, obs, params) * weights).sum())


def np_soft_tree(params, obs, temperature):
    """Reference soft-tree logits [N, A] in float64: every root-to-leaf path's probability, a
    product of two-class entmax splits on the entmax-weighted features, times the leaf's logits."""
    w, b, leaves = (np.asarray(params[k], np.float64) for k in ("weights", "bias", "leaf_logits"))
    split = (np.asarray(obs, np.float64) @ np_entmax15(w / temperature).T - b) / temperature  # [N, I]
    right = np_entmax15(np.stack([split, np.zeros_like(split)], axis=-1))[..., 0]
    out = np.zeros((len(obs), A))
    for leaf in range(2**DEPTH):
        weight, node = np.ones(len(obs)), 0
        for level in range(DEPTH):
            go_right = (leaf >> (DEPTH - 1 - level)) & 1
            weight = weight * (right[:, node] if go_right else 1 - right[:, node])
            node = 2 * node + 1 + go_right
        out += weight[:, None] * leaves[leaf]
    return out


def random_soft_tree(seed=3, scale=1.0):
    params = trees.init_soft_tree(jax.random.key(seed), DEPTH, D, A, scale=scale)
    return jax.tree.map(lambda p: np.asarray(p, np.float32), params)


@pytest.mark.parametrize("temperature", [1.0, 0.5])
def test_soft_tree_forward_and_gradient_match_numpy(temperature):
    params = random_soft_tree()
    obs = np.random.default_rng(1).normal(size=(16, D)).astype(np.float32)
    out = np.asarray(trees.soft_tree_logits(params, jnp.asarray(obs), temperature))
    np.testing.assert_allclose(out, np_soft_tree(params, obs, temperature), atol=1e-5)
    beta = np.asarray(trees.soft_tree_features(params, temperature))
    assert (beta >= 0).all() and np.allclose(beta.sum(-1), 1.0, atol=1e-6) and (beta == 0).any()  # sparse
    weights = np.random.default_rng(2).normal(size=(16, A))
    grads = jax.grad(lambda p: jnp.sum(trees.soft_tree_logits(p, jnp.asarray(obs), temperature) * weights))(params)
    assert_gradient_matches(grads, params, lambda p: (np_soft_tree(p, obs, temperature) * weights).sum())


def test_discretised_soft_tree_equals_its_hard_evaluation():
    params, temperature = random_soft_tree(), 0.5
    w, b, leaves = (np.asarray(params[k], np.float64) for k in ("weights", "bias", "leaf_logits"))
    beta = np_entmax15(w / temperature)
    obs = np.random.default_rng(5).normal(size=(200, D)).astype(np.float32)
    expected = []
    for x in obs:  # walk the soft tree, each node reduced to its heaviest feature
        node = 0
        for _ in range(DEPTH):
            f = np.argmax(beta[node])
            node = 2 * node + 1 + int(x[f] > b[node] / beta[node, f])
        expected.append(np.argmax(leaves[node - (2**DEPTH - 1)]))
    hard = trees.crisp_soft_tree(params, temperature)
    np.testing.assert_array_equal(np.asarray(trees.greedy(hard, jnp.asarray(obs))), expected)
    policy = TreePolicy("CartPole-v1", [f"x{i}" for i in range(D)], ["a", "b", "c"], hard.feature, hard.threshold,
                        hard.leaf_logits)
    np.testing.assert_array_equal(policy.act(obs), expected)


def test_axis_aligned_soft_tree_is_its_discretisation_away_from_the_thresholds():
    """Where every node's feature weights are one-hot, the discretisation drops nothing: at a low
    temperature the soft tree's logits are exactly the reached leaf's for states further than 2 T
    from every threshold."""
    params, temperature = random_soft_tree(), 0.01
    feature = np.random.default_rng(6).integers(0, D, size=2**DEPTH - 1)
    params = {**params, "weights": np.eye(D, dtype=np.float32)[feature] * 10.0}  # entmax15(10 e_j / T) = e_j
    hard = trees.crisp_soft_tree(params, temperature)
    np.testing.assert_array_equal(np.asarray(hard.feature), feature)
    np.testing.assert_allclose(np.asarray(hard.threshold), params["bias"], rtol=1e-6)
    obs = np.random.default_rng(7).normal(size=(500, D)).astype(np.float32)
    far = np.all(np.abs(obs[:, feature] - params["bias"]) > 2.5 * temperature, axis=1)
    assert far.sum() > 100
    soft = np.asarray(trees.soft_tree_logits(params, jnp.asarray(obs[far]), temperature))
    np.testing.assert_allclose(soft, np.asarray(trees.hard_logits(hard, jnp.asarray(obs[far]))), atol=1e-6)


def hand_tree(feature, threshold, leaf_actions, num_actions=2):
    return TreePolicy("CartPole-v1", ["x0", "x1"], [f"a{i}" for i in range(num_actions)], feature, threshold,
                      np.eye(num_actions)[leaf_actions])


@pytest.mark.parametrize("feature,threshold,leaves,internal,kept_leaves", [
    # every split matters: 3 internal + 4 leaves
    ([0, 1, 1], [0.0, 0.5, -0.5], [0, 1, 1, 0], 3, 4),
    # the left subtree's two leaves agree: its split is redundant
    ([0, 1, 1], [0.0, 0.5, -0.5], [1, 1, 1, 0], 2, 3),
    # left of x0 <= 0, the test x0 <= 1 always holds: its right leaf is unreachable
    ([0, 0, 1], [0.0, 1.0, -0.5], [0, 1, 1, 0], 2, 3),
    # right of x0 <= 0, the test x0 <= -1 never holds: its left leaf is unreachable
    ([0, 1, 0], [0.0, 0.5, -1.0], [0, 1, 1, 0], 2, 3),
    # all leaves one action: a single leaf
    ([0, 1, 1], [0.0, 0.5, -0.5], [1, 1, 1, 1], 0, 1),
])
def test_node_count_prunes_unreachable_and_redundant_nodes(feature, threshold, leaves, internal, kept_leaves):
    """Internal nodes and leaves of the pruned tree, each counted against the hand count; the
    parameters are one per split threshold plus one per leaf."""
    c = hand_tree(feature, threshold, leaves).complexity()
    assert (c["internal"], c["leaves"]) == (internal, kept_leaves)
    assert c["nodes"] == c["parameters"] == internal + kept_leaves


@pytest.mark.parametrize("threshold,nodes", [
    (5.0, 1),  # every x0 in [-1, 1] is <= 5: only the left leaf is reachable
    (-1.0, 3),  # x0 = -1 goes left, the rest right: both sides reachable
    (-1.5, 1),  # no x0 in [-1, 1] is <= -1.5: only the right leaf
    (1.0, 1),  # every x0 <= 1
])
def test_pruning_keeps_only_what_the_observation_space_reaches(threshold, nodes):
    """SYMPOL prunes splits outside the observation space: a split whose threshold leaves no
    state of ``feature_bounds`` on one side is dropped."""
    policy = TreePolicy("CartPole-v1", ["x0", "x1"], ["a0", "a1"], [0], [threshold], np.eye(2),
                        feature_bounds=[(-1.0, 1.0), (None, None)])
    assert policy.complexity()["nodes"] == nodes
    assert TreePolicy("CartPole-v1", ["x0", "x1"], ["a0", "a1"], [0], [threshold], np.eye(2)).complexity()["nodes"] == 3
    grid = np.stack([np.linspace(-1, 1, 101), np.zeros(101)], axis=1)
    kept = policy.pruned()
    assert len({policy.act(x) for x in grid}) == (2 if nodes == 3 else 1) and (nodes == 3) == hasattr(kept, "left")


def test_feature_bounds_round_trip_and_bad_bounds_are_refused():
    doc = TreePolicy("CartPole-v1", ["x0", "x1"], ["a0", "a1"], [0], [0.5], np.eye(2),
                     feature_bounds=[(-1.0, 1.0), (None, 2.0)]).to_dict()
    assert doc["feature_bounds"] == [[-1.0, 1.0], [None, 2.0]]
    assert TreePolicy.from_dict(json.loads(json.dumps(doc))).to_dict() == doc
    for bad in ([[1.0, -1.0], [None, None]], [[-1.0, 1.0]], [[-1.0, "a"], [None, None]]):
        with pytest.raises(PolicyFormatError, match="feature_bounds"):
            TreePolicy.from_dict({**doc, "feature_bounds": bad})


def test_pruning_keeps_the_greedy_policy():
    policy = hand_tree([0, 0, 0], [0.0, 1.0, -1.0], [0, 1, 1, 0])
    # x0 <= 0 -> left: x0 <= 1 always -> a0; x0 > 0 -> right: x0 <= -1 never -> a0 -> one leaf a0
    assert policy.complexity()["nodes"] == 1 and policy.text() == "a0"
    obs = np.random.default_rng(0).normal(size=(100, 2)) * 3
    assert (policy.act(obs) == 0).all()


@pytest.mark.slow
@pytest.mark.parametrize("algo,steps,measure,threshold", [
    ("sympol", 30_000, "final_return_mean", 100.0),  # SYMPOL learns the hard tree itself
    # D-SDT learns a soft tree and only then discretises it: the learning is in the soft policy
    ("dsdt", 100_000, "final_return_stochastic_mean", 40.0),
])
def test_learner_improves_on_cartpole_and_its_tree_file_works_in_every_command(algo, steps, measure, threshold,
                                                                               tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["train", "--algo", algo, "--env", "CartPole-v1", "--total-steps", str(steps), "--eval-episodes", "10",
            "--out", str(out)]
    assert cli.main(argv) == 0, capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["algo"] == algo and summary["total_env_steps"] <= steps
    assert summary[measure] > threshold, summary  # uniform random: ~22
    rows = list(csv.DictReader((out / "curves.csv").read_text().splitlines()))
    assert list(rows[0]) == ["seed", "update", "env_steps", "return_mean", "entropy", "lr_scale"] + (
        ["plateau_return"] if algo == "sympol" else [])   # D-SDT runs without the plateau schedule
    assert all(0 <= float(r["entropy"]) <= np.log(2) + 1e-6 for r in rows)
    path = out / "policy_seed0.json"
    doc = json.loads(path.read_text())
    assert doc["format"] == "nsac-tree/1" and doc["depth"] == json.loads((out / "config.json").read_text())["depth"]
    cartpole, cartpole_params = envs.make("CartPole-v1")
    assert doc["feature_bounds"] == [list(b) for b in space_bounds(cartpole.observation_space(cartpole_params))]
    assert doc["feature_bounds"][0] == [-4.800000190734863, 4.800000190734863] and doc["feature_bounds"][1] == [None, None]
    policy = TreePolicy.load(path)
    assert TreePolicy.from_dict(json.loads(policy.to_json())).to_dict() == policy.to_dict()  # round trip
    capsys.readouterr()
    # nsac eval of the file gives the return of the trained hard tree, evaluated here through the jitted path
    assert cli.main(["eval", "--policy", str(path), "--env", "CartPole-v1", "--episodes", "10", "--json"]) == 0
    evaluated = json.loads(capsys.readouterr().out)["return_mean"]
    env, env_params = envs.make("CartPole-v1")
    hard = trees.HardTree(jnp.asarray(policy.feature, jnp.int32), jnp.asarray(policy.threshold),
                          jnp.asarray(policy.leaf_logits))
    returns = evaluate(jax.random.key(0), env, env_params, lambda obs, mask: trees.greedy(hard, obs, mask), 10, 500)
    assert evaluated == pytest.approx(float(jnp.mean(returns)))
    assert cli.main(["rules", "--policy", str(path)]) == 0
    text = capsys.readouterr().out
    assert text.startswith("decision tree for CartPole-v1") and f"{policy.complexity()['nodes']} nodes" in text
    state = [0.01, -0.2, 0.03, 0.4]
    assert cli.main(["explain", "--policy", str(path), "--state", ",".join(map(str, state)), "--json"]) == 0
    explained = json.loads(capsys.readouterr().out)
    assert explained["action"] == policy.act(state) and len(explained["path"]) == policy.depth
    assert cli.main(["export", "--policy", str(path), "--format", "python", "--out", str(tmp_path / "tree.py")]) == 0
    spec = importlib.util.spec_from_file_location("exported_tree", tmp_path / "tree.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    states = np.random.default_rng(0).normal(size=(300, 4)) * [1.0, 1.0, 0.1, 1.0]
    assert [module.act(list(s)) for s in states] == list(policy.act(states))
    np.testing.assert_array_equal([module.logits(list(s)) for s in states], policy.logits(states))
    assert cli.main(["rules", "--policy", str(path), "--plot", str(tmp_path / "p")]) == 2


def test_tree_files_refuse_bad_input_with_one_line(tmp_path, capsys):
    policy = hand_tree([0, 1, 1], [0.0, 0.5, -0.5], [0, 1, 1, 0])
    doc = policy.to_dict()
    for bad in ({**doc, "feature": [0, 1, 7]}, {**doc, "depth": 3}, {**doc, "threshold": [0, 1]}):
        (tmp_path / "bad.json").write_text(json.dumps(bad))
        assert cli.main(["rules", "--policy", str(tmp_path / "bad.json")]) == 2
        err = capsys.readouterr().err
        assert err.startswith("policy: ") and err.count("\n") == 1


def test_configs_validate_eagerly_and_take_the_papers_values():
    c = tree_learners.SympolConfig(env="CartPole-v1")
    assert (c.depth, c.num_envs, c.rollout_steps, c.num_epochs, c.clip_range) == (7, 7, 64, 7, 0.1)
    assert sum(u * c.steps_per_update * 2**k for k, u in enumerate(c.stage_updates)) <= c.total_steps
    assert (c.dynamic_buffer, c.dynamic_batch, c.reduce_lr) == (True, True, True)
    d = tree_learners.DSDTConfig(env="Acrobot-v1")
    assert (d.depth, d.dynamic_buffer, d.dynamic_batch, d.reduce_lr) == (6, False, True, False)
    assert tree_learners.DSDTConfig(env="Blackjack-v1").reduce_lr  # an env they did not tune: their argument default
    assert tree_learners.make_dsdt_trainer(d).critic.activation == "relu"  # the authors' critic
    with pytest.raises(ValueError, match=r"depth: expected an integer in \[1, 12\]"):
        tree_learners.SympolConfig(depth=0)
    with pytest.raises(ValueError, match="normalize_obs"):
        tree_learners.DSDTConfig(normalize_obs=True)
    with pytest.raises(ValueError, match="buffer_stages"):
        tree_learners.SympolConfig(buffer_stages=0)
    with pytest.raises(ValueError, match="critic_init"):
        tree_learners.DSDTConfig(critic_init="zeros")


def test_critic_init_lecun_normal_is_flax_dense_default_and_is_left_out_of_the_stored_config():
    """``critic_init = "lecun_normal"`` draws the critic as a stack of flax ``Dense`` layers with
    their default initialisers (the authors' ``mlp.py``); the default stays orthogonal and out of
    ``to_dict``, so cells stored before the field match."""
    import flax.linen as nn

    class Plain(nn.Module):
        @nn.compact
        def __call__(self, x):
            for width in (8, 8):
                x = nn.relu(nn.Dense(width)(x))
            return nn.Dense(1)(x)[..., 0]

    obs = jnp.ones((3, 4))
    key = jax.random.key(3)
    config = tree_learners.DSDTConfig(env="CartPole-v1", hidden=(8, 8), critic_init="lecun_normal")
    ours = tree_learners.make_dsdt_trainer(config).critic.init(key, obs)
    plain = Plain().init(key, obs)
    assert jax.tree.all(jax.tree.map(lambda a, b: bool(jnp.array_equal(a, b)), ours, plain))
    orthogonal = tree_learners.make_dsdt_trainer(tree_learners.DSDTConfig(env="CartPole-v1", hidden=(8, 8)))
    assert not jnp.array_equal(orthogonal.critic.init(key, obs)["params"]["Dense_0"]["kernel"],
                               plain["params"]["Dense_0"]["kernel"])
    assert "critic_init" not in tree_learners.DSDTConfig(env="CartPole-v1").to_dict()
    assert config.to_dict()["critic_init"] == "lecun_normal"


def authors_loop(total, envs, steps, dynamic_buffer, dynamic_batch, stages=8):
    """(rollout steps per env, minibatches averaged per actor step) of each update of the
    authors' loop (``ppo_gymnax.py``), stopping before an update past ``total``."""
    done, out = 0, []
    while True:
        factor = int(2 ** (np.ceil((done + 1) * stages / (1 + total)) - 1))
        rollout = steps * (factor if dynamic_buffer else 1)
        if done + envs * rollout > total:
            return out
        out.append((rollout, factor if dynamic_batch else 1))
        done += envs * rollout


@pytest.mark.parametrize("config", [
    tree_learners.SympolConfig(env="CartPole-v1"),  # the growing buffer and batch
    tree_learners.DSDTConfig(env="CartPole-v1"),  # static rollouts (one phase), the growing batch
    tree_learners.DSDTConfig(env="Acrobot-v1", total_steps=300_000, dynamic_batch=False),
])
def test_phases_follow_the_authors_buffer_and_batch_schedule(config):
    trainer = tree_learners.make_sympol_trainer(config) if isinstance(config, tree_learners.SympolConfig) else \
        tree_learners.make_dsdt_trainer(config)
    phases = trainer.phases()
    rollouts = [p.setting.rollout_steps for p in phases for _ in range(p.updates)]
    done = np.cumsum([0] + [config.num_envs * r for r in rollouts])[:-1]
    updates = [(r, int(config.accumulation(g))) for r, g in zip(rollouts, done)]
    assert updates == authors_loop(config.total_steps, config.num_envs, config.rollout_steps, config.dynamic_buffer,
                                   config.dynamic_batch)
    assert len(phases) == len(set(rollouts))  # one phase (one compilation) per rollout length
    starts = np.cumsum([0] + [p.updates for p in phases])[:-1]
    assert [p.setting.first_update for p in phases] == list(starts)
    assert [p.setting.first_env_steps for p in phases] == [config.num_envs * sum(r for r, _ in updates[:s])
                                                          for s in starts]


def tiny_dsdt(**overrides):
    fields = dict(env="CartPole-v1", num_envs=2, rollout_steps=32, minibatch_size=32, num_epochs=1, depth=2,
                  total_steps=4_096, eval_every=320, plateau_episodes=2, plateau_patience=2, reduce_lr=True)
    return tree_learners.DSDTConfig(**{**fields, **overrides})


def np_reduce_on_plateau(values, patience, factor, rtol=1e-4):
    """The scale after each value of a minimising plateau schedule (optax's rule, no cooldown)."""
    best, count, scale, scales = np.inf, 0, 1.0, []
    for value in values:
        if value < (1 - rtol) * best:
            best, count = value, 0
        else:
            count += 1
        if count == patience:
            scale, count = scale * factor, 0
        scales.append(scale)
    return scales


def test_plateau_schedule_evaluates_each_period_once_and_scales_as_a_python_reference():
    config = tiny_dsdt()
    metrics = {k: np.asarray(v) for k, v in jax.jit(tree_learners.make_dsdt_train(config))(jax.random.key(0))
               .metrics.items()}
    steps_before = metrics["env_steps"] - config.num_envs * config.rollout_steps
    due, last = [], 0
    for u, steps in enumerate(steps_before):  # the first update, then the first update of each new period
        due.append(u == 0 or steps // config.eval_every > last)
        last = steps // config.eval_every if due[-1] else last
    np.testing.assert_array_equal(np.isfinite(metrics["plateau_return"]), due)
    scores = metrics["plateau_return"][np.array(due)]
    expected = np.array(np_reduce_on_plateau(scores, config.plateau_patience, config.plateau_factor))
    np.testing.assert_allclose(metrics["lr_scale"][np.array(due)], expected)
    np.testing.assert_array_equal(metrics["lr_scale"], expected[np.cumsum(due) - 1])  # held between evaluations
    assert expected.min() < 1.0 and sum(due) == 1 + (steps_before[-1] // config.eval_every)


@pytest.mark.slow  # ~9 s of training: the group .ci/run runs with -m slow
def test_plateau_scale_multiplies_the_actor_steps_and_leaves_the_critic_alone():
    trainer = tree_learners.make_dsdt_trainer(tiny_dsdt())
    state = trainer.init(jax.random.key(0))
    grads = jax.tree.map(lambda p: jax.random.normal(jax.random.key(1), p.shape), state.params)

    def steps(scale):
        scaled = state.replace(plateau=state.plateau._replace(scale=jnp.float32(scale)))
        return trainer.optimizer(None, scaled).update(grads, state.opt_state, state.params)[0]

    full, quarter = steps(1.0), steps(0.25)
    for a, b in zip(jax.tree.leaves(full[0]), jax.tree.leaves(quarter[0])):
        np.testing.assert_allclose(np.asarray(b), 0.25 * np.asarray(a), rtol=1e-6)
    for a, b in zip(jax.tree.leaves(full[1]), jax.tree.leaves(quarter[1])):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("field,value,message", [("plateau_factor", 1.0, "(0, 1)"), ("eval_every", 0, ">= 1"),
                                                 ("reduce_lr", 1, "true or false")])
def test_plateau_fields_are_checked(field, value, message):
    with pytest.raises(ValueError, match=field) as info:
        tiny_dsdt(**{field: value}).validate()
    assert message in str(info.value)
