"""Training loop: determinism, shapes and finiteness on every built-in env, the actor gradient,
learning on CartPole, warm-start hand-over."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from nsac_jax.core import boosting
from nsac_jax.core.rules import empty_ensemble
from nsac_jax.learning.config import NSACConfig
from nsac_jax.learning.nsac import make_train, make_trainer, policy_gradient_loss

FAST = dict(critic_epochs=1, critic_minibatches=2, num_thresholds=4, newton_steps=2)  # tiny runs, quicker still


def test_same_key_same_result_bit_for_bit(tiny):
    train = jax.jit(make_train(NSACConfig(env="CartPole-v1", **tiny(3, **FAST))))
    a = train(jax.random.key(3))
    b = train(jax.random.key(3))
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(jax.random.key_data(x) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else x),
                                      np.asarray(jax.random.key_data(y) if jnp.issubdtype(y.dtype, jax.dtypes.prng_key) else y))


# CartPole and HVAC (the largest observation) by default; the other envs in the slow group
SLOW = pytest.mark.slow


@pytest.mark.parametrize("env_id", ["CartPole-v1", pytest.param("MountainCar-v0", marks=SLOW),
                                    pytest.param("Acrobot-v1", marks=SLOW), pytest.param("Blackjack-v1", marks=SLOW),
                                    pytest.param("Postman-v0", marks=SLOW), "HVAC-1Zone-v0"])
def test_shapes_and_finite_on_builtin_envs(env_id, tiny):
    config = NSACConfig(env=env_id, **tiny(3, **FAST))
    result = jax.jit(make_train(config))(jax.random.key(0))
    spec = envs.spec(env_id)
    assert result.ensemble.features.shape == (spec.num_actions, 3, 2)
    assert result.metrics["env_steps"].shape == (config.num_updates,)
    assert np.all(np.isfinite(np.asarray(result.ensemble.weights)))
    for name in ("value_loss", "entropy", "actor_loss"):
        assert np.all(np.isfinite(np.asarray(result.metrics[name]))), name
    assert int(result.metrics["rules"][-1]) >= 1


def test_actor_score_gradient_matches_jax_grad_of_written_out_loss():
    rng = np.random.default_rng(0)
    n, num_a = 50, 3
    scores = jnp.asarray(rng.normal(size=(n, num_a)), jnp.float32)
    actions = jnp.asarray(rng.integers(0, num_a, n))
    adv = jnp.asarray(rng.normal(size=n), jnp.float32)
    old = jax.nn.log_softmax(scores)
    loss = policy_gradient_loss(kl_coef=0.0, entropy_coef=0.0)
    legal = jnp.ones((n, num_a), bool)
    grad = jax.vmap(jax.grad(loss))(scores, (actions, adv, old, legal)) / n

    def direct(f):
        return -jnp.mean(adv * jax.nn.log_softmax(f)[jnp.arange(n), actions])

    np.testing.assert_allclose(np.asarray(grad), np.asarray(jax.grad(direct)(scores)), rtol=1e-5, atol=1e-7)
    # the paper's closed form g_ia = -A_i (1[a = a_i] - pi(a|s_i)), per sample
    probs = jax.nn.softmax(scores)
    closed = -adv[:, None] * (jax.nn.one_hot(actions, num_a) - probs) / n
    np.testing.assert_allclose(np.asarray(grad), np.asarray(closed), rtol=1e-5, atol=1e-7)
    ens = empty_ensemble(num_a, 4, 2)
    x = jnp.asarray(rng.normal(size=(n, 2)), jnp.float32)
    batch = boosting.Batch(x, (actions, adv, jax.nn.log_softmax(jnp.zeros((n, num_a))), legal), jnp.full(n, 1.0 / n), None)
    g0 = boosting.score_gradient(ens, batch, loss)
    closed0 = -adv[:, None] * (jax.nn.one_hot(actions, num_a) - 1.0 / num_a) / n
    np.testing.assert_allclose(np.asarray(g0), np.asarray(closed0), rtol=1e-5, atol=1e-7)


def test_cartpole_improves_over_uniform_policy():
    config = NSACConfig(env="CartPole-v1", total_steps=40_000, num_rules=6)
    result = jax.jit(make_train(config))(jax.random.key(1))
    returns = np.asarray(result.metrics["return_mean"])
    # the uniform policy averages about 22 on CartPole
    assert np.nanmean(returns[-10:]) > 60, returns[-10:]


@pytest.mark.slow
def test_warm_start_hands_over_the_critic(tiny):
    config = NSACConfig(env="CartPole-v1", warm_start_steps=4 * 16 * 4, **tiny(6, **FAST))
    trainer = make_trainer(config)
    key = jax.random.key(0)
    warm = jax.jit(trainer.init)(key)
    cold = jax.jit(make_trainer(NSACConfig(env="CartPole-v1", **tiny(3, **FAST))).init)(key)
    changed = [not np.allclose(a, b) for a, b in zip(jax.tree.leaves(warm.critic_params), jax.tree.leaves(cold.critic_params))]
    assert any(changed), "warm start did not train the critic"
    assert not bool(jnp.any(warm.ensemble.rule_mask)), "the rule actor must start empty"
    first, _ = jax.jit(trainer.update)(warm)
    assert int(first.update) == 1 and int(warm.update) == 0


def _tested_features(ensemble) -> set[int]:
    used = np.asarray(ensemble.cond_mask) & np.asarray(ensemble.rule_mask)[..., None]
    return set(np.asarray(ensemble.features)[used].tolist())


@pytest.mark.slow
def test_actor_exclude_keeps_features_out_of_the_rules(tiny):
    names = envs.spec("CartPole-v1").feature_names
    base = tiny(6, **FAST, num_rules=4)
    free = jax.jit(make_train(NSACConfig(env="CartPole-v1", **base)))(jax.random.key(1))
    used = _tested_features(free.ensemble)
    assert used, "the unrestricted run tests no feature: the check below would be vacuous"
    excluded = tuple(names[i] for i in sorted(used)[:2])
    kept = jax.jit(make_train(NSACConfig(env="CartPole-v1", actor_exclude=excluded, **base)))(jax.random.key(1))
    assert int(kept.metrics["rules"][-1]) >= 1
    assert not _tested_features(kept.ensemble) & {names.index(n) for n in excluded}


def test_actor_exclude_traces_on_hvac_5zone(tiny):
    """The allowed-feature mask is built eagerly: building it from the env under trace failed here."""
    config = NSACConfig(env="HVAC-5Zone-v0", actor_exclude=("heating_setpoint", "cooling_setpoint"), **tiny(3, **FAST))
    trainer = make_trainer(config)
    assert trainer.rule_features.sum() == trainer.obs_dim - 2
    state = jax.eval_shape(trainer.init, jax.random.key(0))
    jax.eval_shape(trainer.update, state, None)


def test_actor_exclude_validation():
    with pytest.raises(ValueError, match="actor_exclude.*not features of CartPole-v1"):
        make_trainer(NSACConfig(actor_exclude=("pole_angel",)))
    with pytest.raises(ValueError, match="actor_exclude.*excludes all 4"):
        make_trainer(NSACConfig(actor_exclude=envs.spec("CartPole-v1").feature_names))
    with pytest.raises(ValueError, match="actor_exclude.*distinct"):
        make_trainer(NSACConfig(actor_exclude=("pole_angle", "pole_angle")))
    with pytest.raises(ValueError, match="actor_exclude: expected a tuple"):
        make_trainer(NSACConfig(actor_exclude=["pole_angle"]))
    assert NSACConfig.from_dict({"actor_exclude": ["pole_angle"]}).actor_exclude == ("pole_angle",)


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="num_rules"):
        make_trainer(NSACConfig(num_rules=0))
    with pytest.raises(ValueError, match="max_conditions"):
        make_trainer(NSACConfig(env="MountainCar-v0", max_conditions=99))
    with pytest.raises(ValueError, match="gamma"):
        make_trainer(NSACConfig(gamma=1.5))
    with pytest.raises(ValueError, match="env"):
        make_trainer(NSACConfig(env="NoSuchEnv-v0"))
    with pytest.raises(ValueError, match="unknown key"):
        NSACConfig.from_dict({"num_rulez": 3})


def test_per_env_defaults_apply_at_construction_and_explicit_values_win():
    """NSACConfig(env="MountainCar-v0") from Python gets MountainCar's preset (what makes it learn),
    an explicit value wins over the preset, and config.json's dict holds the resolved values."""
    from nsac_jax.learning.defaults import PRESETS

    config = NSACConfig(env="MountainCar-v0")
    for field, value in PRESETS["MountainCar-v0"].items():
        assert getattr(config, field) == value, field
    assert NSACConfig(env="MountainCar-v0", gamma=0.9, entropy_coef=0.0).gamma == 0.9
    assert NSACConfig(env="MountainCar-v0", entropy_coef=0.0).entropy_coef == 0.0
    cartpole = NSACConfig(env="CartPole-v1")
    assert (cartpole.gamma, cartpole.entropy_coef, cartpole.normalize_critic_obs) == (0.99, 0.0, False)
    assert NSACConfig.from_dict(config.to_dict()) == config
    assert None not in config.to_dict().values()


def test_a_variant_takes_its_family_row_updated_by_its_own(monkeypatch):
    """Postman-Fixed-v0 (family Postman-v0) gets its own preset, Postman-v0 does not; where both
    rows exist, the variant's values win and the family's others still apply."""
    from nsac_jax.learning.defaults import PRESETS

    fixed = NSACConfig(env="Postman-Fixed-v0")
    for field, value in PRESETS["Postman-Fixed-v0"].items():
        assert getattr(fixed, field) == value, field
    for env in ("Postman-v0", "CartPole-v1"):
        config = NSACConfig(env=env)
        assert (config.count_bonus, config.count_actions, config.max_conditions, config.trust_states) == (0.0, False, 3, 0)
    monkeypatch.setattr(NSACConfig, "ENV_DEFAULTS", {"Postman-v0": {"gamma": 0.9, "count_bonus": 1.0},
                                                      "Postman-Fixed-v0": {"count_bonus": 2.0}})
    merged = NSACConfig(env="Postman-Fixed-v0")
    assert (merged.gamma, merged.count_bonus) == (0.9, 2.0)
    assert NSACConfig(env="Postman-v0").count_bonus == 1.0


def test_every_per_env_default_names_a_field_that_takes_it():
    """A preset key whose field has a non-None default would be silently ignored: refuse it here."""
    import dataclasses

    from nsac_jax.running.learners import ALGOS

    for algo in ALGOS.values():
        cls = algo.config_cls
        defaults = {f.name: f.default for f in dataclasses.fields(cls)}
        rows = {**getattr(cls, "ENV_DEFAULTS", {}), **getattr(cls, "LOCAL", {}), **getattr(cls, "ZOO", {})}
        unknown = [env for env in rows if not envs.is_known(env)]
        assert not unknown, (algo.name, unknown)  # a misspelt id would never apply
        tables = [cls.DEFAULTS] + [cls.env_defaults(env) for env in [*rows, *envs.list_envs()[:8]]]
        for table in tables:
            for key in table:
                assert key in defaults and defaults[key] is None, (algo.name, key)


@pytest.mark.slow  # two training runs, 40 s in a suite run beside two benchmarks: the group .ci/run runs with -m slow
def test_greedy_eval_every_records_greedy_returns_and_leaves_training_as_it_was(tiny):
    """``greedy_eval_every``: the updates that cross a multiple of that many env steps record the
    mean return of greedy episodes, the others NaN, and the run is the same as without them."""
    plain = NSACConfig(env="CartPole-v1", **tiny(6, **FAST))
    evaluated = NSACConfig(env="CartPole-v1", **tiny(6, **FAST), greedy_eval_every=128, greedy_eval_episodes=3)
    a = jax.jit(make_train(plain))(jax.random.key(5))
    b = jax.jit(make_train(evaluated))(jax.random.key(5))
    for x, y in zip(jax.tree.leaves(a.ensemble), jax.tree.leaves(b.ensemble)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    np.testing.assert_array_equal(np.asarray(a.metrics["return_mean"]), np.asarray(b.metrics["return_mean"]))
    assert "greedy_return" not in a.metrics
    greedy = np.asarray(b.metrics["greedy_return"])
    due = np.asarray(b.metrics["env_steps"]) % 128 == 0   # 64 env steps per update: every second one
    assert due.tolist() == [False, True] * 3
    assert np.all(np.isnan(greedy[~due])) and np.all((greedy[due] >= 8) & (greedy[due] <= 500))
    with pytest.raises(ValueError, match="greedy_eval_every"):
        NSACConfig(env="CartPole-v1", greedy_eval_every=-1).validate()
    with pytest.raises(ValueError, match="greedy_eval_episodes"):
        NSACConfig(env="CartPole-v1", greedy_eval_every=100, greedy_eval_episodes=0).validate()
    with pytest.raises(ValueError, match="greedy_eval_episodes: the episodes of greedy_eval_every"):
        NSACConfig(env="CartPole-v1", greedy_eval_episodes=10).validate()
    host = dataclasses.replace(envs.spec("HVAC-1Zone-v0"), id="sinergym:stand-in", host_bound=True)
    with pytest.raises(ValueError, match="greedy_eval_every: expected 0 for sinergym:stand-in"):
        NSACConfig(env="HVAC-1Zone-v0", greedy_eval_every=35040).validate(host)
