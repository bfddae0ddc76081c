"""``step_validation``: the surrogate gain and the validated step against pure-numpy references
on random inputs, the halves a rollout is split into, the config check, and a training run whose
every update keeps only steps that gain on the held-out half."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import tiny_fields
from test_replacement_bound import random_ensemble

from nsac_jax.core import boosting
from nsac_jax.core.rules import log_probs
from nsac_jax.learning.config import NSACConfig
from nsac_jax.learning.nsac import (
    BACKTRACK_HALVINGS,
    KLBound,
    make_train,
    make_trainer,
    rules_changed,
    standard_error,
    surrogate_gain,
    surrogate_terms,
    validated_step,
)


def random_batch(rng, n, a, d, old):
    x = rng.standard_normal((n, d)).astype(np.float32)
    mask = rng.uniform(size=(n, a)) < 0.7
    mask[np.arange(n), rng.integers(0, a, n)] = True
    old_logp = np.asarray(log_probs(old, jnp.asarray(x), jnp.asarray(mask)))
    action = np.array([rng.choice(np.flatnonzero(m)) for m in mask], np.int32)
    adv = rng.standard_normal(n).astype(np.float32)
    return boosting.Batch(jnp.asarray(x), (jnp.asarray(action), jnp.asarray(adv), jnp.asarray(old_logp),
                                           jnp.asarray(mask)), jnp.full(n, 1.0 / n), None), action, adv, old_logp


def numpy_gain(ensemble, batch, action, adv, old_logp):
    new_logp = np.asarray(log_probs(ensemble, batch.x, batch.targets[3]), np.float64)
    return np.mean([(np.exp(new_logp[i, action[i]] - old_logp[i, action[i]]) - 1) * adv[i] for i in range(len(adv))])


def numpy_kl(ensemble, batch, old_logp):
    mask = np.asarray(batch.targets[3])
    new_logp = np.asarray(log_probs(ensemble, batch.x, batch.targets[3]), np.float64)
    return np.mean([sum(np.exp(old_logp[i, j]) * (old_logp[i, j] - new_logp[i, j]) for j in np.flatnonzero(mask[i]))
                    for i in range(len(mask))])


@pytest.mark.parametrize("seed", range(4))
def test_surrogate_gain_matches_numpy(seed):
    rng = np.random.default_rng(seed)
    old, new = random_ensemble(rng, 3, 4, 5), random_ensemble(rng, 3, 4, 5)
    batch, action, adv, old_logp = random_batch(rng, 60, 3, 5, old)
    assert float(surrogate_gain(batch, new)) == pytest.approx(numpy_gain(new, batch, action, adv, old_logp),
                                                               rel=1e-4, abs=1e-6)
    assert abs(float(surrogate_gain(batch, old))) < 1e-6   # the rollout policy gains nothing over itself


def numpy_standard_error(terms, num_envs, blocks=4):
    """Standard error of the mean from ``blocks`` stretches of steps per env (terms step-major)."""
    per_env = np.asarray(terms, np.float64).reshape(-1, num_envs)
    length = per_env.shape[0] // blocks
    means = [per_env[b * length:(b + 1) * length, e].mean() for b in range(blocks) for e in range(num_envs)]
    return np.std(means, ddof=1) / np.sqrt(len(means))


def test_the_standard_error_uses_per_env_stretches_of_steps():
    terms = np.random.default_rng(0).standard_normal(4 * 21).astype(np.float32)   # 21 steps: 1 left out
    assert float(standard_error(jnp.asarray(terms), 4)) == pytest.approx(numpy_standard_error(terms[:80], 4), rel=1e-5)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("z, max_kl", [(0.0, 0.0), (1.0, 0.0), (0.0, 0.05)])
def test_validated_step_takes_the_best_scale_or_keeps_the_old_ensemble(seed, z, max_kl):
    rng = np.random.default_rng(seed)
    old = random_ensemble(rng, 3, 4, 5)
    # the new ensemble keeps some of old's rules (reweighted) and changes others (seeds 0-2:
    # grows only into old's free slots, seeds 3-5: also replaces rules)
    other = random_ensemble(rng, 3, 4, 5)
    keep = jnp.asarray(rng.uniform(size=(3, 4)) < 0.5) | (old.rule_mask if seed < 3 else False)
    new = jax.tree.map(lambda o, n: jnp.where(keep.reshape(keep.shape + (1,) * (o.ndim - 2)), o, n), old, other)
    new = new.replace(weights=jnp.where(keep, old.weights + jnp.asarray(rng.standard_normal((3, 4)), jnp.float32),
                                        other.weights))
    batch, action, adv, old_logp = random_batch(rng, 80, 3, 5, old)
    chosen, scale, gain = validated_step(batch, old, new, 4, z, (KLBound(batch, max_kl),) if max_kl > 0 else ())
    # reference: every scale's interpolated weights; the best gain if positive and above z
    # standard errors, else the old ensemble
    changed = np.asarray(rules_changed(old, new))
    w_old = np.where(np.asarray(old.rule_mask) & ~changed, np.asarray(old.weights), 0.0)
    gains, terms = [], []
    for t in 0.5 ** np.arange(BACKTRACK_HALVINGS + 1):
        w = jnp.asarray(w_old + t * (np.asarray(new.weights) - w_old), jnp.float32)
        gains.append(numpy_gain(new.replace(weights=w), batch, action, adv, old_logp))
        if max_kl > 0 and numpy_kl(new.replace(weights=w), batch, old_logp) > max_kl:
            gains[-1] = -np.inf
        terms.append(np.asarray(surrogate_terms(batch, new.replace(weights=w))))
    if np.any(np.asarray(old.rule_mask) & changed):   # a replacement: the whole step or none
        gains = gains[:1]
    gains = np.asarray(gains)
    best = int(np.argmax(gains))
    kept = gains[best] > 0 and gains[best] > z * numpy_standard_error(terms[best], 4)
    best_t, best_gain = (0.5**best, gains[best]) if kept else (0.0, 0.0)
    assert float(scale) == pytest.approx(best_t)
    assert float(gain) == pytest.approx(best_gain, rel=1e-3, abs=1e-6)
    if best_t == 0.0:
        for o, c in zip(jax.tree.leaves(old), jax.tree.leaves(chosen)):
            np.testing.assert_array_equal(np.asarray(o), np.asarray(c))
    else:
        np.testing.assert_array_equal(np.asarray(chosen.features), np.asarray(new.features))
        np.testing.assert_allclose(np.asarray(chosen.weights), w_old + best_t * (np.asarray(new.weights) - w_old),
                                   rtol=1e-6, atol=1e-6)


def test_an_odd_number_of_envs_is_refused_naming_the_field():
    with pytest.raises(ValueError, match="step_validation: \"halves\" .*even num_envs >= 2, got 3"):
        NSACConfig(env="CartPole-v1", num_envs=3, step_validation="halves").validate()


def test_the_halves_are_the_envs_halves_and_swap_on_odd_updates():
    config = NSACConfig(env="CartPole-v1", step_validation="halves", **tiny_fields(2, num_envs=4, rollout_steps=3))
    trainer = make_trainer(config)
    state = trainer.init(jax.random.key(0))
    _, traj, _, _ = trainer.rollout(jax.random.key(1), state)
    adv = jnp.arange(12, dtype=jnp.float32).reshape(3, 4)   # advantage = 4 * step + env
    for update, (fit_envs, held_envs) in ((0, ((0, 1), (2, 3))), (1, ((2, 3), (0, 1)))):
        fit, held = trainer.split_batches(traj, adv, jnp.int32(update))
        for batch, env_ids in ((fit, fit_envs), (held, held_envs)):
            np.testing.assert_array_equal(np.asarray(batch.x), np.asarray(traj.obs[:, env_ids]).reshape(6, -1))
            np.testing.assert_array_equal(np.asarray(batch.targets[0]), np.asarray(traj.action[:, env_ids]).ravel())


def test_an_unknown_mode_is_refused_naming_the_choices():
    with pytest.raises(ValueError, match="step_validation: expected one of \\['off', 'halves', 'next'\\], got True"):
        NSACConfig(env="CartPole-v1", step_validation=True).validate()


@functools.cache
def validated_metrics(mode, updates=8):
    config = NSACConfig(env="CartPole-v1", step_validation=mode, **tiny_fields(updates, num_rules=3))
    return jax.tree.map(np.asarray, jax.jit(make_train(config))(jax.random.key(5)).metrics)


@pytest.mark.parametrize("mode", [pytest.param(m, marks=pytest.mark.slow) for m in ("halves", "next")])  # ~10 s each
def test_training_keeps_only_steps_that_gain_on_held_out_data(mode):
    m = validated_metrics(mode)
    scale, gain = m["step_scale"], m["validation_gain"]
    assert np.all((scale == 0) == (gain == 0)) and np.all(gain >= 0)
    assert np.all(np.isin(scale, np.append(0.5 ** np.arange(BACKTRACK_HALVINGS + 1), 0.0)))
    assert np.any(scale > 0), "CartPole's early steps should gain on held-out data"
    assert np.all(m["kl"][scale == 0] < 1e-6)   # a rejected step leaves the rollout policy
    if mode == "next":   # nothing to check at the first update, nor right after a step was taken
        assert scale[0] == 0 and not np.any((scale[:-1] > 0) & (scale[1:] > 0))


@pytest.mark.slow
def test_next_takes_the_proposal_fitted_to_the_last_rollout():
    config = NSACConfig(env="CartPole-v1", step_validation="next", **tiny_fields(8, num_rules=3))
    trainer = make_trainer(config)
    state, update = trainer.init(jax.random.key(5)), jax.jit(trainer.update)
    taken = 0
    for _ in range(8):
        before, proposal, pending = state.ensemble, state.proposal, bool(state.has_proposal)
        state, metrics = update(state)
        scale = float(metrics["step_scale"])
        if scale > 0:   # the last proposal's rules, its weights scaled toward the old ones
            taken += 1
            assert pending and not bool(state.has_proposal)
            np.testing.assert_array_equal(np.asarray(state.ensemble.features), np.asarray(proposal.features))
            w_old = np.where(np.asarray(before.rule_mask & ~rules_changed(before, proposal)), np.asarray(before.weights), 0)
            np.testing.assert_allclose(np.asarray(state.ensemble.weights),
                                       w_old + scale * (np.asarray(proposal.weights) - w_old), rtol=1e-5, atol=1e-6)
        else:
            for a, b in zip(jax.tree.leaves(before), jax.tree.leaves(state.ensemble)):
                np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
            assert bool(state.has_proposal)
    assert taken >= 1


@pytest.mark.slow
def test_step_validity_scores_the_step_on_the_batch_it_was_fitted_to_and_on_the_next():
    from benchmarks import step_validity

    r = step_validity.measure("cartpole", seeds=1, updates=3)
    per_seed = {k: np.asarray(v) for k, v in r["per_seed"].items()}
    assert all(v.shape == (1, 3) for v in per_seed.values())
    # the step is fitted to raise the in-sample surrogate: positive there at every update
    assert np.all(per_seed["in_sample"] > 0) and np.all(np.isfinite(per_seed["held_out"]))
    assert r["held_out_mean"] == pytest.approx(per_seed["held_out"].mean())
