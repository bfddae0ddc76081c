"""Imitation of a controller (``nsac imitate``), starting training from a policy file
(``--init-policy``), the packaged RBC and the stochastic final evaluation in ``summary.json``."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import envs
from envs import hvac, postman
from nsac_jax.cli.main import main
from nsac_jax.core.rules import RuleEnsemble, logits, pad_ensemble
from nsac_jax.learning.config import NSACConfig
from nsac_jax.learning.imitate import imitate
from nsac_jax.learning.nsac import make_trainer
from nsac_jax.policies.policy import RulePolicy

HVAC = "HVAC-1Zone-v0"


def seasonal_policy_file(path) -> str:
    """The two-rule seasonal controller as a policy file: action 8 always weighs 1, action 4 weighs
    2 from June to September (the RBC's decisions)."""
    spec = envs.spec(HVAC)
    actions = [{"name": n, "rules": []} for n in spec.action_names]
    actions[8]["rules"] = [{"weight": 1.0, "conditions": []}]
    actions[4]["rules"] = [{"weight": 2.0, "conditions": [
        {"feature": "month", "index": 0, "op": ">=", "threshold": 6.0},
        {"feature": "month", "index": 0, "op": "<=", "threshold": 9.0}]}]
    policy = {"format": "nsac-policy/1", "env": HVAC, "feature_names": list(spec.feature_names),
              "action_names": list(spec.action_names), "actions": actions}
    path.write_text(json.dumps(policy))
    return str(path)


def test_rule_based_controller_is_the_seasonal_setpoints():
    names = envs.spec(HVAC).feature_names
    obs = np.zeros((12, len(names)), np.float32)
    obs[:, 0] = np.arange(1, 13)
    expected = [4 if 6 <= m <= 9 else 8 for m in range(1, 13)]   # heat 16/cool 26 in summer, else heat 20/cool 23.25
    assert np.asarray(hvac.rule_based_controller(jnp.asarray(obs), names)).tolist() == expected


@pytest.mark.slow  # a whole imitation fit, 39 s in a suite run beside two benchmarks: the group .ci/run runs with -m slow
def test_imitate_reproduces_a_seasonal_rule_controller_exactly(tmp_path):
    """Fitted on a year of the controller's own states, with the rules on the calendar features
    (the controller reads the month), the imitation's greedy action is the controller's on every
    visited state (35,040). (With every feature allowed the rules also use the zone temperature,
    which follows the setpoints, and miss a few states at the season changes.)"""
    controller = seasonal_policy_file(tmp_path / "seasonal.json")
    calendar = ("month", "day_of_month", "hour")
    result = imitate(HVAC, controller, num_rules=2, max_states=1024,
                     exclude=tuple(n for n in envs.spec(HVAC).feature_names if n not in calendar))
    reference = RulePolicy.load(controller).act(result.x)
    assert set(np.unique(result.actions)) == {4, 8} and np.array_equal(result.actions, reference)
    assert np.array_equal(result.policy.act(result.x), reference)
    assert result.agreement == 1.0
    out = tmp_path / "imitated.json"
    assert main(["imitate", "--env", HVAC, "--controller", "constant:3", "--rules", "1", "--steps", "200",
                 "--out", str(out)]) == 0
    assert np.all(RulePolicy.load(out).act(result.x[:200]) == 3)


def test_imitate_refuses_bad_controllers_with_one_line(tmp_path, capsys):
    for controller in ("constant:10", "rbc", "nothing.json"):
        env = "CartPole-v1" if controller == "rbc" else HVAC
        assert main(["imitate", "--env", env, "--controller", controller, "--out", str(tmp_path / "p.json")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "--controller" in err


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(0, 3), st.integers(0, 2))
def test_pad_ensemble_keeps_the_logits(seed, extra_rules, extra_conditions):
    rng = np.random.default_rng(seed)
    a, k, c, d = 3, 2, 2, 4
    ens = RuleEnsemble(jnp.asarray(rng.integers(0, d, (a, k, c)), jnp.int32),
                       jnp.asarray(rng.normal(size=(a, k, c)), jnp.float32),
                       jnp.asarray(rng.choice([-1.0, 1.0], (a, k, c)), jnp.float32),
                       jnp.asarray(rng.random((a, k, c)) < 0.7), jnp.asarray(rng.normal(size=(a, k)), jnp.float32),
                       jnp.asarray(rng.random((a, k)) < 0.8))
    x = jnp.asarray(rng.normal(size=(50, d)), jnp.float32)
    padded = pad_ensemble(ens, k + extra_rules, c + extra_conditions)
    assert padded.weights.shape == (a, k + extra_rules) and padded.features.shape == (a, k + extra_rules, c + extra_conditions)
    np.testing.assert_array_equal(np.asarray(logits(padded, x)), np.asarray(logits(ens, x)))


def test_init_policy_starts_the_actor_from_the_file(tmp_path, tiny):
    """The initial ensemble gives the file's logits (pure-Python rule evaluation) on random states."""
    path = seasonal_policy_file(tmp_path / "seasonal.json")
    trainer = make_trainer(NSACConfig(env=HVAC, init_policy=path, **tiny(num_rules=4, max_conditions=3)))
    state = trainer.init(jax.random.key(0))
    policy = RulePolicy.load(path)
    x = np.random.default_rng(0).uniform(0, 13, (40, trainer.obs_dim)).astype(np.float32)
    got = np.asarray(logits(state.ensemble, jnp.asarray(x)))
    np.testing.assert_array_equal(got, np.stack([policy.logits(row) for row in x]))
    assert state.ensemble.weights.shape == (trainer.num_actions, 4)


@pytest.mark.slow
def test_critic_warmup_fits_the_critic_with_the_starting_actor_fixed(tmp_path, tiny):
    """``critic_warmup_steps``: init equals a Python loop of rollout + critic epochs from the cold
    init (the starting rules untouched), and the env steps count the warm-up."""
    spec = envs.spec("CartPole-v1")
    actions = [{"name": n, "rules": []} for n in spec.action_names]
    actions[1]["rules"] = [{"weight": 2.0, "conditions": [{"feature": "pole_angle", "index": 2, "op": ">=", "threshold": 0.0}]}]
    path = tmp_path / "lean_right.json"
    path.write_text(json.dumps({"format": "nsac-policy/1", "env": "CartPole-v1", "feature_names": list(spec.feature_names),
                                "action_names": list(spec.action_names), "actions": actions}))
    fields = tiny(5, critic_epochs=1, critic_minibatches=2)
    warmup = 2 * fields["num_envs"] * fields["rollout_steps"]
    trainer = make_trainer(NSACConfig(env="CartPole-v1", init_policy=str(path), critic_warmup_steps=warmup, **fields))
    cold = make_trainer(NSACConfig(env="CartPole-v1", init_policy=str(path), **fields))
    key = jax.random.key(0)
    warm, initial = jax.jit(trainer.init)(key), jax.jit(cold.init)(key)
    expected, rollout, critic_update = initial, jax.jit(cold.rollout), jax.jit(cold.critic_update)
    for _ in range(2):
        k, rollout_key, critic_key = jax.random.split(expected.key, 3)
        runner, traj, _, expected = rollout(rollout_key, expected)
        _, expected, _ = critic_update(critic_key, expected, traj)
        expected = expected.replace(runner=runner, key=k)
    for a, b in zip(jax.tree.leaves(warm.critic_params), jax.tree.leaves(expected.critic_params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(warm.runner.obs), np.asarray(expected.runner.obs))
    assert not np.allclose(np.asarray(jax.tree.leaves(warm.critic_params)[0]),
                           np.asarray(jax.tree.leaves(initial.critic_params)[0])), "the critic did not learn"
    assert int(jnp.sum(initial.ensemble.rule_mask)) == 1
    for a, b in zip(jax.tree.leaves(warm.ensemble), jax.tree.leaves(initial.ensemble)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert int(warm.update) == 0 and trainer.config.num_updates == 3
    _, metrics = jax.jit(trainer.update)(warm)
    assert int(metrics["env_steps"]) == 3 * fields["num_envs"] * fields["rollout_steps"]
    with pytest.raises(ValueError, match="critic_warmup_steps: expected fewer than"):
        NSACConfig(env="CartPole-v1", critic_warmup_steps=fields["total_steps"], **fields)


def test_init_policy_from_another_env_is_refused_unless_names_match(tmp_path, capsys, tiny_flags, monkeypatch):
    path = seasonal_policy_file(tmp_path / "seasonal.json")
    code = main(["train", "--env", "CartPole-v1", "--init-policy", path, *tiny_flags(), "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "init_policy" in err and "different observation or action names" in err
    # another env with the same feature and action names (as real Sinergym's 5Zone env has) takes it;
    # registered for this test only, so no EnergyPlus is needed
    from envs import registry

    other = "Same-Names-As-HVAC-v0"
    monkeypatch.setitem(registry._REGISTRY, other, registry._REGISTRY["HVAC-1Zone-v0"])
    assert NSACConfig(env=other, init_policy=path).validate(envs.spec(other)).init_policy == path
    with pytest.raises(ValueError, match="init_policy: .* num_rules = 1"):
        NSACConfig(env=HVAC, init_policy=path, num_rules=1, max_conditions=1)


def test_masked_cross_entropy_is_the_cross_entropy_over_legal_actions():
    from nsac_jax.learning.imitate import masked_cross_entropy

    rng = np.random.default_rng(0)
    for _ in range(20):
        score = jnp.asarray(rng.normal(size=6) * 3, jnp.float32)
        mask = jnp.asarray(rng.random(6) < 0.5).at[int(rng.integers(6))].set(True)
        action = int(rng.choice(np.flatnonzero(np.asarray(mask))))
        p = np.exp(np.asarray(score, np.float64)) * np.asarray(mask)
        expected = -np.log(p[action] / p.sum())
        np.testing.assert_allclose(float(masked_cross_entropy(score, (action, mask))), expected, rtol=1e-5, atol=1e-6)
        grad = np.asarray(jax.grad(masked_cross_entropy)(score, (action, mask)))
        assert np.all(np.isfinite(grad)) and np.all(grad[~np.asarray(mask)] == 0)
    one = jnp.zeros(6, bool).at[2].set(True)   # a single legal action: loss 0, finite gradient and Hessian
    assert float(masked_cross_entropy(jnp.ones(6), (2, one))) == 0.0
    assert np.all(np.isfinite(np.asarray(jax.hessian(masked_cross_entropy)(jnp.ones(6), (2, one)))))


@pytest.mark.slow
def test_masked_imitation_of_letter_order_on_postman_records_the_mask(tmp_path, capsys):
    """Fitted on its own states over the legal actions only, the rule policy's masked greedy action
    is the letter-order controller's on every visited state, and its file says it is masked. The
    file, as a controller, acts with the env's masks."""
    out = tmp_path / "masked.json"
    assert main(["imitate", "--env", "Postman-Fixed-v0", "--controller", "letter-order", "--action-mask", "--rules", "6",
                 "--num-envs", "8", "--max-states", "1600", "--out", str(out)]) == 0
    assert "on 100.00% of 1600 visited states" in capsys.readouterr().out   # unmasked, the same fit: 98.8%
    assert RulePolicy.load(out).action_mask
    again = imitate("Postman-Fixed-v0", str(out), num_rules=6, num_envs=8, max_states=1600, action_mask=True)
    assert again.agreement == 1.0   # the file's greedy actions over legal ones: the controller's
    assert np.array_equal(again.actions, postman.CONTROLLERS["letter-order"](jnp.asarray(again.x), 3))


def test_masked_imitation_refuses_with_one_line(tmp_path, capsys):
    """The mask on an env without one, a controller that takes illegal actions (its masked loss
    would be infinite, so the fit would stay empty), a Postman controller elsewhere."""
    with pytest.raises(ValueError, match="--action-mask"):
        imitate("CartPole-v1", "constant:0", num_rules=1, steps=10, action_mask=True)
    for env, controller, message in (("CartPole-v1", "constant:0", "--action-mask: CartPole-v1 has no action masks"),
                                     ("Postman-Fixed-v0", "constant:pickup", "takes an illegal action"),
                                     ("CartPole-v1", "letter-order", "not a Postman env")):
        mask = ["--action-mask"] if "Postman" in env or controller == "constant:0" else []
        assert main(["imitate", "--env", env, "--controller", controller, *mask, "--steps", "50",
                     "--out", str(tmp_path / "p.json")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err
