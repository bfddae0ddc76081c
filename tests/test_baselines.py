"""Baselines (A2C, PPO, DQN, Q-table): each learns a small task on a tiny budget through
``nsac train --algo X`` (which writes the contract's files and evaluates with the one shared
greedy evaluation), configs validate eagerly with RL-Zoo defaults per env, the Q-table file
format round-trips, and the NSAC warm start runs the A2C update of the baseline."""

import csv
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import blackjack
from nsac_jax import cli
from nsac_jax.baselines import a2c, dqn, ppo, qtable
from nsac_jax.learning.evaluate import evaluate
from nsac_jax.running.learners import ALGOS

# (algo, env, total steps, TOML overrides, threshold on the mean greedy return). The uniform
# random policy scores about 22 on CartPole-v1.
CASES = [
    ("a2c", "CartPole-v1", 20_000, "", 100.0),
    ("ppo", "CartPole-v1", 20_000, "", 150.0),
    ("dqn", "CartPole-v1", 12_000,
     "hidden = [64, 64]\nrollout_steps = 64\ngradient_steps = 32\nlearning_starts = 500\nexploration_fraction = 0.3\n", 60.0),
    ("qtable", "CartPole-v1", 60_000, "", 60.0),
]


@pytest.mark.slow  # end-to-end: the group .ci/run runs with -m slow
@pytest.mark.parametrize("algo,env_id,steps,toml,threshold", CASES, ids=[c[0] for c in CASES])
def test_baseline_learns_via_cli_and_writes_the_outputs(algo, env_id, steps, toml, threshold, tmp_path, capsys,
                                                        monkeypatch):
    import nsac_jax.running.runner as tc

    calls = []  # the final evaluations go through the one shared function: greedy, then sampled
    monkeypatch.setattr(tc, "evaluate", lambda *a, **k: calls.append((a[3], a[7] if len(a) > 7 else k.get("sample")))
                        or evaluate(*a, **k))
    argv = ["train", "--algo", algo, "--env", env_id, "--total-steps", str(steps), "--seed", "0",
            "--eval-episodes", "10", "--out", str(tmp_path / "run")]
    if toml:
        (tmp_path / "c.toml").write_text(toml)
        argv += ["--config", str(tmp_path / "c.toml")]
    assert cli.main(argv) == 0, capsys.readouterr().err
    out = tmp_path / "run"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["algo"] == algo and summary["env"] == env_id and summary["seeds"] == 1
    assert summary["total_env_steps"] <= steps and summary["complexity"] is None
    assert summary["final_return_mean"] > threshold, summary["final_return_per_seed"]
    assert len(calls) == 2 and all(callable(greedy) for greedy, _ in calls)
    assert [sample is None for _, sample in calls] == [True, False]
    assert summary["final_return_stochastic_mean"] is not None
    rows = list(csv.DictReader((out / "curves.csv").read_text().splitlines()))
    # the per-update diagnostics each learner has (issue 15: "for every learner that has them")
    diagnostics = {"a2c": ["entropy", "value_loss"], "ppo": ["entropy"], "dqn": [], "qtable": []}[algo]
    assert list(rows[0]) == ["seed", "update", "env_steps", "return_mean", *diagnostics] and len(rows) > 2
    for row in rows:
        assert 0 <= float(row.get("entropy", 0)) <= np.log(2) + 1e-6 and float(row.get("value_loss", 0)) >= 0
    assert (out / "curves.png").exists()
    config = json.loads((out / "config.json").read_text())
    assert config["total_steps"] == steps and all(v is not None for v in config.values())
    assert (out / "policy_seed0.json").exists() == (algo == "qtable")


def test_qtable_learns_blackjack_natively_and_its_file_round_trips():
    config = qtable.QTableConfig(env="Blackjack-v1", total_steps=100_000)
    trainer = qtable.make_trainer(config)
    assert trainer.encoding["mode"] == "native" and not trainer.encoding["hashed"]
    assert trainer.encoding["table_size"] == 28 * 10 * 2
    state = jax.jit(qtable.make_train(config))(jax.random.key(0)).state
    # exact value of the greedy policy over every observation (DP), against uniform random -0.394
    grid = np.stack(np.meshgrid(np.arange(22), np.arange(11), np.arange(2), indexing="ij"), -1).reshape(-1, 3)
    hit = np.asarray(trainer.greedy(state, jnp.asarray(grid, jnp.float32))).reshape(blackjack.POLICY_SHAPE)
    params = envs.make("Blackjack-v1")[1]
    value = blackjack.policy_value(params, hit)
    assert value > -0.12, value
    doc = json.loads(json.dumps(trainer.policy_json(state)))
    assert doc["format"] == "nsac-qtable/1"
    policy = qtable.QTablePolicy.from_dict(doc)
    obs = np.asarray(grid[grid[:, 0] >= 4], np.float32)
    np.testing.assert_array_equal(policy.act(obs), np.asarray(trainer.greedy(state, jnp.asarray(obs))))
    with pytest.raises(ValueError, match="format"):
        qtable.QTablePolicy.from_dict({**doc, "format": "nsac-policy/1"})


def test_qtable_encodings_hash_large_spaces_and_numpy_matches_jax():
    rng = np.random.default_rng(0)
    for env_id, mode, hashed in (("Postman-v0", "native", True), ("Acrobot-v1", "uniform", False),
                                 ("HVAC-1Zone-v0", "uniform", True)):
        trainer = qtable.make_trainer(qtable.QTableConfig(env=env_id))
        enc = trainer.encoding
        assert (enc["mode"], enc["hashed"]) == (mode, hashed), env_id
        low, high = np.asarray(enc["low"]), np.asarray(enc["high"])
        obs = (low + (high - low) * rng.uniform(-0.1, 1.1, (200, low.size))).astype(np.float32)
        if mode == "native":
            obs = np.round(obs)
        idx = np.asarray(qtable.state_index(enc, jnp.asarray(obs)))
        np.testing.assert_array_equal(idx, qtable.state_index(enc, obs, xp=np))
        assert idx.min() >= 0 and idx.max() < enc["table_size"]


def test_configs_use_zoo_values_per_env_and_validate_eagerly():
    assert {"nsac", "a2c", "ppo", "dqn", "qtable"} <= set(ALGOS)
    assert ppo.PPOConfig().rollout_steps == 32 and ppo.PPOConfig().gamma == 0.98
    acro = ppo.PPOConfig(env="Acrobot-v1")
    assert (acro.num_envs, acro.rollout_steps, acro.gae_lambda, acro.num_epochs) == (16, 256, 0.94, 4)
    assert ppo.PPOConfig(env="Postman-v0").rollout_steps == 256  # no zoo entry: SB3 defaults
    cart = dqn.DQNConfig()
    assert (cart.lr, cart.batch_size, cart.buffer_size, cart.target_update_interval, cart.rollout_steps,
            cart.gradient_steps, cart.hidden) == (2.3e-3, 64, 100_000, 10, 256, 128, (256, 256))
    assert a2c.A2CConfig().num_envs == 8 and a2c.A2CConfig(env="MountainCar-v0").num_envs == 16
    # observation normalisation: the zoo's VecNormalize for A2C/PPO on Acrobot and MountainCar,
    # ours on the HVAC surrogates, off elsewhere (and for DQN on classic control, as in the zoo)
    for cls in (ppo.PPOConfig, a2c.A2CConfig):
        assert [cls(env=e).normalize_obs for e in ("CartPole-v1", "Acrobot-v1", "MountainCar-v0", "HVAC-5Zone-v0")] == [
            False, True, True, True]
    assert [dqn.DQNConfig(env=e).normalize_obs for e in ("Acrobot-v1", "HVAC-1Zone-v0")] == [False, True]
    assert ppo.PPOConfig(env="Acrobot-v1", normalize_obs=False).normalize_obs is False
    # explicit values win over the zoo; from_dict(to_dict()) round-trips
    c = ppo.PPOConfig(env="Acrobot-v1", num_envs=4, rollout_steps=32)
    assert ppo.PPOConfig.from_dict(c.to_dict()) == c
    for cls, values, field in (
        (ppo.PPOConfig, {"num_envs": 0}, "num_envs"),
        (ppo.PPOConfig, {"num_envs": 2, "rollout_steps": 4, "minibatch_size": 9}, "minibatch_size"),
        (ppo.PPOConfig, {"lr_schedule": "cosine"}, "lr_schedule"),
        (a2c.A2CConfig, {"gamma": 1.5}, "gamma"),
        (dqn.DQNConfig, {"gradient_steps": -2}, "gradient_steps"),
        (dqn.DQNConfig, {"buffer_size": 10}, "buffer_size"),
        (qtable.QTableConfig, {"discretization": "kmeans"}, "discretization"),
        (qtable.QTableConfig, {"bins": 0}, "bins"),
    ):
        with pytest.raises(ValueError, match=f"^{field}: "):
            cls(**values)
    with pytest.raises(ValueError, match="^num_envs: expected an integer"):
        ppo.PPOConfig.from_dict({"num_envs": 2.5})
    with pytest.raises(ValueError, match="unknown key 'num_rules'"):
        a2c.A2CConfig.from_dict({"num_rules": 3})


@pytest.mark.parametrize("algo", ["ppo", pytest.param("sympol", marks=pytest.mark.slow), "dsdt"])  # sympol ~10 s
def test_init_seed_shares_the_networks_and_nothing_else(algo):
    """``init_seed >= 0``: two seeds start from the same actor and critic parameters, another
    ``init_seed`` from other ones, but the seeds' envs and keys still differ; at -1 (left out of
    ``to_dict``, so stored configs stay as they were) each seed draws its own networks."""
    from nsac_jax.baselines.ppo import shared_init_keys
    from nsac_jax.running.runner import seed_keys

    cls = ALGOS[algo].config_cls
    assert "init_seed" not in cls().to_dict() and cls().to_dict(full=True)["init_seed"] == -1
    shared = cls(init_seed=7)
    assert shared.to_dict()["init_seed"] == 7 and cls.from_dict(shared.to_dict()) == shared
    with pytest.raises(ValueError, match="^init_seed: expected an integer in \\[-1, "):
        cls(init_seed=-2)

    def starts(config):
        init = jax.vmap(ALGOS[algo].make_trainer(config).init)
        return init(seed_keys(7, 2))  # nsac train --seed 7 --seeds 2: the run keys of init_seed 7's seed

    def same(tree):
        return all(np.array_equal(leaf[0], leaf[1]) for leaf in jax.tree.leaves(tree))

    state = starts(shared)
    assert same(state.params) and not same(state.runner.obs) and not same(jax.random.key_data(state.key))
    other = starts(cls(init_seed=8))
    assert not all(np.array_equal(a[0], b[0]) for a, b in zip(jax.tree.leaves(state.params), jax.tree.leaves(other.params)))
    own = starts(cls())
    assert not same(own.params[0]) and not same(own.params[1])
    # the shared keys are none of the run's keys (seed 7 of base 7 would otherwise share its
    # initialisation's randomness with its own rollouts)
    run = jax.random.key_data(seed_keys(7, 4))
    for k in shared_init_keys(7):
        assert not any(np.array_equal(jax.random.key_data(k), r) for r in run)


@pytest.mark.parametrize("algo", ["a2c", "ppo", "dqn"])
def test_normalize_obs_feeds_the_networks_running_normalised_observations(algo):
    from nsac_jax.learning.normalize import normalize

    extra = {"dqn": dict(rollout_steps=8, learning_starts=0, gradient_steps=2, buffer_size=1000, batch_size=16)}.get(algo, {})
    config = ALGOS[algo].config_cls(env="MountainCar-v0", num_envs=4, total_steps=4 * 64, normalize_obs=True, **extra)
    trainer = ALGOS[algo].make_trainer(config)
    state = jax.jit(trainer.init)(jax.random.key(0))
    assert float(state.obs_stats.count) == config.num_envs          # seeded with the reset observations
    state, _ = jax.jit(lambda s: trainer.run(s, 2))(state)
    assert float(state.obs_stats.count) == config.num_envs * (1 + 2 * config.rollout_steps)
    obs = jnp.array([[-0.5, 0.0], [-1.1, 0.05], [0.4, -0.06]], jnp.float32)
    params = state.params if algo == "dqn" else (state.params[0] if algo == "ppo" else state.actor_params)
    net = trainer.q_network if algo == "dqn" else trainer.actor
    expected = jnp.argmax(net.apply(params, normalize(state.obs_stats, obs)), axis=-1)
    np.testing.assert_array_equal(np.asarray(trainer.greedy(state, obs)), np.asarray(expected))
    # MountainCar's velocity is ~1e-2 and its position ~1: normalised, both are O(1)
    z = normalize(state.obs_stats, obs)
    assert float(jnp.max(jnp.abs(z[:, 1]))) > 1.0


def test_normalize_centres_features_without_spread_and_scales_the_rest():
    from nsac_jax.learning.normalize import init_stats, normalize, update_stats

    stats = update_stats(init_stats(2), jnp.array([[1.0, 5.0], [3.0, 5.0]]))
    z = np.asarray(normalize(stats, jnp.array([[2.0, 7.0], [4.0, 5.0]])))
    np.testing.assert_allclose(z[:, 0], [0.0, 2.0], atol=1e-4)      # mean 2, std 1
    np.testing.assert_allclose(z[:, 1], [2.0, 0.0])                 # no spread yet: centred only


def test_cli_rejects_flags_that_are_not_settings_of_the_algo(capsys):
    assert cli.main(["train", "--algo", "ppo", "--env", "CartPole-v1", "--rules", "4", "--out", "/tmp/unused"]) == 2
    assert "--rules" in capsys.readouterr().err


def test_qtable_q_init_starts_every_entry_there_and_updates_match_a_python_replay():
    """One update from ``q_init`` = 60 against Q-learning written out in Python: epsilon is 1 in
    the first update, so the rollout does not depend on the table and can be replayed."""
    from nsac_jax.baselines.common import epsilon_greedy
    from nsac_jax.learning.rollout import collect

    config = qtable.QTableConfig(env="Postman-Fixed-v0", total_steps=4096, q_init=60.0, num_envs=4, rollout_steps=8)
    trainer = qtable.make_trainer(config)
    state = trainer.init(jax.random.key(3))
    assert float(state.q.min()) == float(state.q.max()) == 60.0
    new_state, _ = jax.jit(trainer.update)(state)
    _, rollout_key = jax.random.split(state.key)
    _, traj = collect(rollout_key, trainer.env, trainer.env_params, state.runner,
                      lambda k, obs, mask: epsilon_greedy(k, state.q[trainer.index(obs)], trainer.legal(mask), 1.0),
                      config.rollout_steps)
    s_all, s2_all = np.asarray(trainer.index(traj.obs)), np.asarray(trainer.index(traj.next_obs))
    a_all, r_all, term_all = np.asarray(traj.action), np.asarray(traj.reward), np.asarray(traj.terminated)
    q = {}  # (row, action) -> value; absent: q_init
    for t in range(config.rollout_steps):
        get = lambda s, a: q.get((s, a), 60.0)  # noqa: E731
        tds: dict = {}
        for e in range(config.num_envs):
            s, a, s2 = int(s_all[t, e]), int(a_all[t, e]), int(s2_all[t, e])
            bootstrap = 0.0 if term_all[t, e] else max(get(s2, b) for b in range(6))
            tds.setdefault((s, a), []).append(float(r_all[t, e]) + config.gamma * bootstrap - get(s, a))
        for sa, values in tds.items():
            q[sa] = get(*sa) + config.lr * sum(values) / len(values)
    learned = np.asarray(new_state.q)
    for (s, a), value in q.items():
        np.testing.assert_allclose(learned[s, a], value, rtol=1e-5)
    touched = np.zeros(learned.shape, bool)
    touched[tuple(np.array(list(q)).T)] = True
    assert np.all(learned[~touched] == 60.0)
    # the file keeps q_init for the rows it leaves out; it acts like the trainer
    doc = json.loads(json.dumps(trainer.policy_json(new_state)))
    assert doc["q_init"] == 60.0
    policy = qtable.QTablePolicy.from_dict(doc)
    unvisited = np.zeros((1, 17), np.float32)  # row 0, col 0, every letter waiting at offset 0
    assert str(int(qtable.state_index(doc["encoding"], unvisited, xp=np)[0])) not in doc["rows"]
    np.testing.assert_array_equal(policy.q_values(unvisited), np.full((1, 6), 60.0, np.float32))
    obs = np.asarray(traj.obs).reshape(-1, 17)
    np.testing.assert_array_equal(policy.act(obs), np.asarray(trainer.greedy(new_state, jnp.asarray(obs))))
    assert "q_init" not in qtable.make_trainer(qtable.QTableConfig(env="Postman-Fixed-v0", q_init=0.0)).policy_json(state)
    # optimistic by default on Postman only (its family: the fixed layout too)
    assert [qtable.QTableConfig(env=e).q_init for e in ("Postman-v0", "Postman-Fixed-v0", "CartPole-v1")] == [60.0, 60.0, 0.0]
    with pytest.raises(ValueError, match="^q_init: "):
        qtable.QTableConfig(q_init=float("inf"))
    with pytest.raises(ValueError, match="q_init"):
        qtable.QTablePolicy.from_dict({**doc, "q_init": "high"})


def test_evaluation_stops_once_every_episode_ended_and_takes_no_step_when_disabled():
    """The shared evaluation against a fixed-length scan over the same keys (the episodes' returns
    do not depend on stopping early), and a vmapped batch of disabled flags returns zeros."""
    from nsac_jax.learning.rollout import env_step, reset_runner

    env, params = envs.make("CartPole-v1")

    def lean(obs, mask):  # push the way the pole turns: episodes of different lengths, all under 500 steps
        return (obs[:, 3] > 0).astype(jnp.int32)

    def fixed_length(key, episodes, steps):
        reset_key, key = jax.random.split(key)
        runner = reset_runner(reset_key, env, params, episodes)

        def step(carry, step_key):
            runner, total, active = carry
            runner, reward, _, done, *_ = env_step(step_key, env, params, runner, lean(runner.obs, runner.mask))
            return (runner, total + jnp.where(active, reward, 0.0), active & ~done), None

        init = (runner, jnp.zeros(episodes), jnp.ones(episodes, bool))
        return jax.lax.scan(step, init, jax.random.split(key, steps))[0][1]

    key = jax.random.key(3)
    got = np.asarray(jax.jit(lambda k: evaluate(k, env, params, lean, 6, 500))(key))
    np.testing.assert_array_equal(got, np.asarray(jax.jit(lambda k: fixed_length(k, 6, 500))(key)))
    assert len(set(got.tolist())) > 1 and got.max() < 500  # episodes end at different steps, all before the limit
    flags = jnp.array([True, False, True])
    batched = np.asarray(jax.jit(jax.vmap(lambda e: evaluate(key, env, params, lean, 6, 500, enabled=e)))(flags))
    np.testing.assert_array_equal(batched, np.stack([got, np.zeros(6), got]))


@pytest.mark.parametrize("algo", ["ppo", "dsdt"])
def test_truncation_terminal_stops_the_bootstrap_at_a_time_limit(algo):
    """A step truncated by the time limit bootstraps from V(s') by default and not with
    ``truncation_terminal`` (the SYMPOL authors' GAE); terminated steps never do. Against
    ``advantages.gae`` called with either terminal flag, on a rollout [S=3, E=2] with one
    truncated and one terminated step."""
    from nsac_jax.learning import advantages as adv_lib
    from nsac_jax.learning.rollout import Transition

    S, E = 3, 2
    rng = np.random.default_rng(0)
    values, next_values, reward = (jnp.asarray(rng.normal(size=(S, E)), jnp.float32) for _ in range(3))
    terminated = jnp.array([[False, False], [False, True], [False, False]])
    done = jnp.array([[False, False], [True, True], [False, False]])  # env 0 truncated at step 1
    zeros = jnp.zeros((S, E, 2))
    traj = Transition(obs=zeros, action=jnp.zeros((S, E), jnp.int32), log_probs=zeros, reward=reward,
                      next_obs=zeros, terminated=terminated, done=done, mask=zeros > 0, next_mask=zeros > 0)
    cls = ALGOS[algo].config_cls
    assert "truncation_terminal" not in cls().to_dict()
    with pytest.raises(ValueError, match="^truncation_terminal: expected true or false"):
        cls(truncation_terminal=1)
    for flag in (False, True):
        config = cls(truncation_terminal=flag)
        adv, targets = ALGOS[algo].make_trainer(config).advantages(traj, values, next_values)
        want = adv_lib.gae(values, next_values, reward, done if flag else terminated, done, config.gamma,
                           config.gae_lambda)
        np.testing.assert_allclose(np.asarray(adv), np.asarray(want), rtol=1e-6)
        np.testing.assert_allclose(np.asarray(targets), np.asarray(want + values), rtol=1e-6)
        # at the truncated step: r + gamma V(s') - V(s) by default, r - V(s) with the flag
        bootstrap = 0.0 if flag else config.gamma * float(next_values[1, 0])
        assert float(adv[1, 0]) == pytest.approx(float(reward[1, 0]) + bootstrap - float(values[1, 0]), rel=1e-5)
