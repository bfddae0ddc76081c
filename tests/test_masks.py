"""Action masks: the masked rule policy and actor loss, the rollout's masks across auto-resets,
the masked baselines' bootstrap, and refusal on envs without masks."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from nsac_jax.baselines import dqn, qtable
from nsac_jax.core import boosting
from nsac_jax.core import rules as rules_lib
from nsac_jax.learning import nsac
from nsac_jax.learning.config import NSACConfig
from nsac_jax.learning.rollout import collect, reset_runner


def _random_ensemble(key, num_actions=6, num_rules=4, num_conditions=2, obs_dim=3):
    k = jax.random.split(key, 4)
    shape = (num_actions, num_rules, num_conditions)
    return rules_lib.RuleEnsemble(
        features=jax.random.randint(k[0], shape, 0, obs_dim),
        thresholds=jax.random.normal(k[1], shape),
        signs=jnp.where(jax.random.bernoulli(k[2], 0.5, shape), 1.0, -1.0),
        cond_mask=jnp.ones(shape, bool),
        weights=3.0 * jax.random.normal(k[3], shape[:2]),
        rule_mask=jnp.ones(shape[:2], bool),
    )


def test_masked_log_probs_sum_to_one_over_legal_actions_and_illegal_ones_are_never_drawn():
    ens = _random_ensemble(jax.random.key(0))
    x = jax.random.normal(jax.random.key(1), (500, 3))
    mask = jax.random.bernoulli(jax.random.key(2), 0.5, (500, 6)).at[:, 0].set(True)
    mask = mask.at[:7].set(jnp.arange(6) == 3)  # one legal action only
    logp = rules_lib.log_probs(ens, x, mask)
    np.testing.assert_allclose(np.exp(np.asarray(logp)).sum(axis=1), 1.0, rtol=1e-5)
    assert np.all(np.isneginf(np.asarray(logp)[~np.asarray(mask)]))
    assert np.all(np.isfinite(np.asarray(logp)[np.asarray(mask)]))
    np.testing.assert_array_equal(np.asarray(logp[:7]), np.where(np.arange(6) == 3, 0.0, -np.inf)[None].repeat(7, 0))
    assert np.all(np.isfinite(np.asarray(rules_lib.entropy(logp, mask))))
    for seed in range(20):
        drawn = rules_lib.sample_actions(jax.random.key(seed), ens, x, mask)
        assert bool(jnp.all(mask[jnp.arange(500), drawn]))
    greedy = rules_lib.greedy_actions(ens, x, mask)
    assert bool(jnp.all(mask[jnp.arange(500), greedy])) and bool(jnp.all(greedy[:7] == 3))
    # mask=None and an all-True mask are the unmasked policy, exactly.
    full = jnp.ones((500, 6), bool)
    np.testing.assert_array_equal(np.asarray(rules_lib.log_probs(ens, x, full)), np.asarray(rules_lib.log_probs(ens, x)))


def test_masked_actor_loss_is_finite_and_gives_illegal_actions_no_gradient():
    loss = nsac.policy_gradient_loss(kl_coef=5.0, entropy_coef=0.1)
    n = 40
    scores = jax.random.normal(jax.random.key(0), (n, 6))
    mask = jax.random.bernoulli(jax.random.key(1), 0.5, (n, 6)).at[:, 2].set(True)
    mask = mask.at[:5].set(jnp.arange(6) == 2)
    old = jax.nn.log_softmax(rules_lib.masked_logits(0.5 * scores, mask))
    actions = jax.random.categorical(jax.random.key(2), old).astype(jnp.int32)
    adv = jax.random.normal(jax.random.key(3), (n,))
    targets = (actions, adv, old, mask)
    value = jax.vmap(loss)(scores, targets)
    grad = jax.vmap(jax.grad(loss))(scores, targets)
    hess = jax.vmap(jax.hessian(loss))(scores, targets)
    assert bool(jnp.all(jnp.isfinite(value))) and bool(jnp.all(jnp.isfinite(grad))) and bool(jnp.all(jnp.isfinite(hess)))
    assert bool(jnp.all(jnp.where(mask, 0.0, grad) == 0.0))
    assert bool(jnp.all(grad[:5] == 0.0)) and bool(jnp.all(hess[:5] == 0.0))  # one legal action: nothing to learn
    # The functional gradient of the boosting step is zero on illegal actions too.
    ens = rules_lib.empty_ensemble(6, 3, 2)
    x = jax.random.normal(jax.random.key(4), (n, 3))
    batch = boosting.Batch(x, targets, jnp.full(n, 1.0 / n), None)
    g = boosting.score_gradient(ens, batch, loss)
    assert bool(jnp.all(jnp.where(mask, 0.0, g) == 0.0))


def test_rollout_hands_the_actor_the_mask_of_each_observation_across_auto_resets():
    env, params = envs.make("Postman-v0")
    params = params.replace(max_steps=7)  # many auto-resets
    ens = _random_ensemble(jax.random.key(0), obs_dim=17)
    seen = []

    def act(key, obs, mask):
        return rules_lib.sample_actions(key, ens, obs, mask), rules_lib.log_probs(ens, obs, mask)

    runner = reset_runner(jax.random.key(1), env, params, 16, masked=True)
    true_mask = jax.vmap(env.action_mask, in_axes=(0, None))
    np.testing.assert_array_equal(runner.mask, true_mask(runner.env_state, params))
    for t in range(3):
        new_runner, traj = jax.jit(lambda k, r: collect(k, env, params, r, act, 10))(jax.random.key(10 + t), runner)
        assert bool(jnp.all(jnp.take_along_axis(traj.mask, traj.action[..., None], -1)))
        np.testing.assert_array_equal(new_runner.mask, true_mask(new_runner.env_state, params))
        seen.append(np.asarray(traj.done).any())
        runner = new_runner
    assert all(seen)
    unmasked = reset_runner(jax.random.key(1), env, params, 16)
    assert bool(jnp.all(unmasked.mask))


def test_masked_nsac_trains_on_postman_and_is_refused_on_an_env_without_masks():
    config = NSACConfig(env="Postman-v0", action_mask=True, num_envs=4, rollout_steps=32, total_steps=4 * 32 * 3,
                        num_rules=3)
    result = jax.jit(nsac.make_train(config))(jax.random.key(0))
    assert bool(jnp.all(result.metrics["finite"]))
    with pytest.raises(ValueError, match="^action_mask: expected false for CartPole-v1"):
        nsac.make_trainer(NSACConfig(env="CartPole-v1", action_mask=True))
    with pytest.raises(ValueError, match="^action_mask: expected true or false"):
        NSACConfig(env="Postman-v0", action_mask=1)


@pytest.mark.slow  # two trainers' compilations, ~20 s: the group .ci/run runs with -m slow
def test_nsac_rollout_samples_only_legal_actions_when_masked():
    """The trainer hands its rollout's sampler each state's mask: a rule "always" of weight 50 on
    pickup (illegal wherever no letter waits) is drawn exactly where it is legal with masks, and
    at every step without them, illegal states included."""
    pickup = envs.spec("Postman-v0").action_names.index("pickup")
    trajs = {}
    for masked in (True, False):
        trainer = nsac.make_trainer(NSACConfig(env="Postman-v0", action_mask=masked, num_envs=8, rollout_steps=64,
                                               num_rules=3))
        state = trainer.init(jax.random.key(0))
        always = state.ensemble.replace(rule_mask=state.ensemble.rule_mask.at[pickup, 0].set(True),
                                        cond_mask=state.ensemble.cond_mask.at[pickup, 0].set(False),
                                        weights=state.ensemble.weights.at[pickup, 0].set(50.0))
        trajs[masked] = jax.tree.map(np.asarray, jax.jit(trainer.rollout)(jax.random.key(1), state.replace(
            ensemble=always))[1])
    masked, unmasked = trajs[True], trajs[False]
    legal_pickup = masked.mask[..., pickup]
    assert legal_pickup.any() and not legal_pickup.all()
    np.testing.assert_array_equal(masked.action == pickup, legal_pickup)  # where legal (p > 1 - 1e-20), never else
    assert np.take_along_axis(masked.mask, masked.action[..., None], -1).all()
    # the same reset states, where pickup is illegal at the first step of some envs, yet drawn in all
    np.testing.assert_array_equal(unmasked.obs[0], masked.obs[0])
    assert not legal_pickup[0].all() and (unmasked.action == pickup).all()


def test_masked_dqn_and_qtable_targets_ignore_illegal_actions():
    trainer = dqn.make_trainer(dqn.DQNConfig(env="Postman-v0", action_mask=True))
    next_q = jnp.array([[5.0, 1.0, 9.0, 0.0, 2.0, 3.0], [5.0, 1.0, 9.0, 0.0, 2.0, 3.0]])
    next_mask = jnp.array([[True, True, False, True, False, False], [False] * 5 + [True]])
    np.testing.assert_array_equal(trainer.bootstrap(next_q, next_mask), [5.0, 3.0])
    unmasked = dqn.make_trainer(dqn.DQNConfig(env="Postman-v0"))
    np.testing.assert_array_equal(unmasked.bootstrap(next_q, next_mask), [9.0, 9.0])
    # Q-table: a few masked updates never act illegally, and greedy acts legally.
    q_trainer = qtable.make_trainer(qtable.QTableConfig(env="Postman-Fixed-v0", action_mask=True, total_steps=256))
    state = q_trainer.init(jax.random.key(0))
    state, _ = jax.jit(q_trainer.update)(state)
    obs, mask = state.runner.obs, state.runner.mask
    assert bool(jnp.all(jnp.take_along_axis(mask, q_trainer.greedy(state, obs, mask)[:, None], -1)))
    assert q_trainer.encoding["mode"] == "native"


def _postman_policy(action_mask):
    from nsac_jax.core.rule_text import Condition, Rule
    from nsac_jax.policies.policy import RulePolicy

    spec = envs.spec("Postman-v0")
    actions = [[] for _ in spec.action_names]
    actions[4] = [Rule(5.0, (Condition(0, "<=", 2.0),))]  # pickup, whenever row <= 2
    actions[0] = [Rule(1.0, ())]
    return RulePolicy(spec.id, spec.feature_names, spec.action_names, actions, action_mask)


def test_masked_policy_records_masks_refuses_to_run_unmasked_and_explains_illegal_actions(tmp_path):
    from nsac_jax.policies.export import export_python
    from nsac_jax.policies.policy import RulePolicy

    policy = _postman_policy(True)
    assert policy.to_dict()["action_mask"] is True and "action_mask" not in _postman_policy(False).to_dict()
    path = tmp_path / "p.json"
    policy.save(path)
    loaded = RulePolicy.load(path)
    assert loaded.action_mask
    obs = np.zeros(17)
    no_pickup = [True] * 4 + [False, True]
    with pytest.raises(ValueError, match="^mask: this policy was trained with action masks"):
        loaded.act(obs)
    assert loaded.act(obs, allow_unmasked=True) == 4 and loaded.act(obs, no_pickup) == 0
    info = loaded.explain(obs, no_pickup)
    assert info["not_legal"] == ["pickup"] and info["probabilities"][4] == 0.0 and info["action"] == 0
    assert sum(f["weight"] for f in info["fired"] if f["action"] == "pickup") == info["logits"][4]
    assert "Not legal in this state (masked, probability 0): pickup." in loaded.describe(obs, no_pickup)
    module = {}
    exec(export_python(loaded), module)
    assert module["TRAINED_WITH_MASK"] is True and module["act"](list(obs), no_pickup) == 0
    assert module["logits"](list(obs), no_pickup)[4] == -np.inf and module["act"](list(obs), allow_unmasked=True) == 4
    with pytest.raises(ValueError, match="^mask"):
        module["act"](list(obs))


def test_cli_explain_of_a_masked_policy_takes_the_mask_or_the_unmasked_flag(tmp_path, capsys):
    from nsac_jax.cli.main import main

    path = tmp_path / "p.json"
    _postman_policy(True).save(path)
    state = ",".join(["0"] * 17)
    capsys.readouterr()
    assert main(["explain", "--policy", str(path), "--state", state, "--mask", "1,1,1,1,0,1", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["action"] == 0 and info["not_legal"] == ["pickup"]
    assert main(["explain", "--policy", str(path), "--state", state, "--allow-unmasked", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["action"] == 4
    assert main(["explain", "--policy", str(path), "--state", state]) == 2  # a masked policy needs a mask
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("nsac explain: mask: this policy was trained with action masks")
    for bad in ("1,1,1,1,0", "1,1,1,1,0,2", "0,0,0,0,0,0"):
        assert main(["explain", "--policy", str(path), "--state", state, "--mask", bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("--mask: expected 6 comma-separated 0/1 values"), err


def test_a_masked_policy_is_refused_on_an_env_without_masks():
    from nsac_jax.core.rule_text import Rule
    from nsac_jax.policies.policy import RulePolicy
    from nsac_jax.running.runner import checked_spec
    from nsac_jax.util.errors import UsageError

    spec = envs.spec("CartPole-v1")
    actions = [[Rule(1.0, ())], []]
    assert checked_spec(RulePolicy(spec.id, spec.feature_names, spec.action_names, actions), "CartPole-v1") == spec
    with pytest.raises(UsageError, match="^--env: the policy was trained with action masks and 'CartPole-v1' has none"):
        checked_spec(RulePolicy(spec.id, spec.feature_names, spec.action_names, actions, True), "CartPole-v1")


def test_masked_qtable_file_records_the_mask_and_refuses_to_act_without_one(tmp_path):
    trainer = qtable.make_trainer(qtable.QTableConfig(env="Postman-Fixed-v0", action_mask=True, total_steps=256))
    state = trainer.init(jax.random.key(0))
    obs = np.asarray(state.runner.obs[:1])
    doc = trainer.policy_json(state)
    assert doc["action_mask"] is True
    row = int(qtable.state_index(doc["encoding"], obs, xp=np)[0])
    doc["rows"] = {str(row): [1.0, 2.0, 3.0, 4.0, 9.0, 0.0]}   # pickup (4) best
    path = tmp_path / "q.json"
    path.write_text(json.dumps(doc))
    policy = qtable.QTablePolicy.load(path)
    with pytest.raises(ValueError, match="^mask: this Q-table was trained with action masks"):
        policy.act(obs)
    assert policy.act(obs, allow_unmasked=True)[0] == 4
    assert policy.act(obs, [[True] * 4 + [False, True]])[0] == 3   # the best legal one
    unmasked = {k: v for k, v in doc.items() if k != "action_mask"}
    assert qtable.QTablePolicy.from_dict(unmasked).act(obs)[0] == 4
    with pytest.raises(ValueError, match="^policy: action_mask: expected true or false"):
        qtable.QTablePolicy.from_dict({**doc, "action_mask": 1})


def test_cli_action_mask_flag_is_refused_in_one_line_on_an_env_without_masks(capsys):
    from nsac_jax.cli.main import main

    assert main(["train", "--env", "CartPole-v1", "--action-mask", "--total-steps", "1024"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["nsac train: action_mask: expected false for CartPole-v1, which has no action masks, got True"]
    assert main(["train", "--env", "Postman-v0", "--algo", "qtable", "--action-mask", "--total-steps", "-3"]) == 2


class _Logits:
    """A stand-in actor whose parameters are its logits, so a loss's gradient is the functional one."""

    @staticmethod
    def apply(params, obs):
        return params


@pytest.mark.parametrize("algo", ["a2c", "ppo"])
def test_masked_a2c_and_ppo_losses_give_illegal_logits_no_gradient(algo):
    """MaskablePPO's convention: the policy loss (A2C's, PPO's clipped surrogate and entropy) on
    logits with illegal ones at -inf has a finite gradient that is 0 on every illegal logit, also
    with one legal action, and not 0 on the legal ones."""
    from nsac_jax.baselines import ppo
    from nsac_jax.learning.networks import policy_loss

    logits = jax.random.normal(jax.random.key(2), (3, 6))
    legal = jnp.array([[True, False, True, True, False, False], [False] * 5 + [True], [True] * 4 + [False] * 2])
    action, adv = jnp.array([2, 5, 0]), jnp.array([1.0, -0.5, 2.0])

    def loss(z):
        if algo == "a2c":
            return policy_loss(_Logits, z, None, action, adv, 0.01, legal)
        logp = jax.nn.log_softmax(rules_lib.masked_logits(z, legal))
        surrogate, entropy = ppo.clipped_surrogate(logp, action, jnp.zeros(3), adv, 0.2, False, legal)
        return surrogate - 0.01 * entropy

    grad = jax.grad(loss)(logits)
    assert bool(jnp.all(jnp.isfinite(grad))) and bool(jnp.all(grad[~legal] == 0))
    assert bool(jnp.any(grad[legal] != 0)) and bool(jnp.isfinite(loss(logits)))


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["a2c", "ppo"])
def test_masked_a2c_and_ppo_update_and_act_over_legal_actions_only(algo):
    """An update on masked Postman is finite; sampled and greedy actions are legal."""
    from nsac_jax.baselines import a2c, ppo

    module, config = {"a2c": (a2c, a2c.A2CConfig), "ppo": (ppo, ppo.PPOConfig)}[algo]
    trainer = module.make_trainer(config(env="Postman-v0", action_mask=True, num_envs=4, rollout_steps=16,
                                         total_steps=4 * 16 * 2))
    state, metrics = jax.jit(trainer.update)(trainer.init(jax.random.key(0)))
    assert bool(metrics["finite"])
    obs, mask = state.runner.obs, state.runner.mask
    draws = jax.vmap(lambda k: trainer.sample(state, k, obs, mask))(jax.random.split(jax.random.key(1), 200))
    assert bool(jnp.all(jnp.take_along_axis(jnp.broadcast_to(mask, draws.shape + (6,)), draws[..., None], -1)))
    assert bool(jnp.all(jnp.take_along_axis(mask, trainer.greedy(state, obs, mask)[:, None], -1)))


@pytest.mark.slow
@pytest.mark.parametrize("masked", [True, False])
def test_masked_qtable_bootstrap_is_the_max_over_legal_next_actions(masked):
    """One transition of a Q-table whose every row is 0 except dropoff at 1000. Dropoff is never
    legal one step after a reset (no letter is carried yet), so the masked target is the reward
    alone and the one changed entry moves by ``lr * (reward - q)``; unmasked, the bootstrap reads
    the illegal 1000."""
    config = qtable.QTableConfig(env="Postman-Fixed-v0", action_mask=masked, num_envs=1, rollout_steps=1,
                                 total_steps=1, lr=0.5, lr_schedule="constant", gamma=0.9)
    trainer = qtable.make_trainer(config)
    state = trainer.init(jax.random.key(4))
    q0 = jnp.zeros_like(state.q).at[:, 5].set(1000.0)
    new = jax.jit(trainer.update)(state.replace(q=q0))[0].q
    changed = np.argwhere(np.asarray(new != q0))
    assert len(changed) == 1
    s, a = changed[0]
    delta = float(new[s, a] - q0[s, a])
    rewards = (-1.0, -10.0)   # a move or a failed pickup, or (a = dropoff) a failed dropoff
    expected = [0.5 * (r + (0.0 if masked else 0.9 * 1000.0) - float(q0[s, a])) for r in rewards]
    assert min(abs(delta - e) for e in expected) < 1e-3, (delta, expected)
