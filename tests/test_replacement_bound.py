"""The KL bound on rule replacement (``max_kl``): the batch KL against a pure-numpy reference, and
in training every kept replacement within the bound (with ``max_kl_refit`` every update), and a
bound that never binds changing no decision."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import tiny_fields

from nsac_jax.core import boosting
from nsac_jax.core.rules import empty_ensemble, log_probs, rule_outputs
from nsac_jax.learning.config import NSACConfig
from nsac_jax.learning.nsac import batch_kl, make_train, make_trainer

# 2 rules per action: the ensembles are full after one update, so most updates try a replacement
FAST = dict(num_rules=2, critic_epochs=1, critic_minibatches=2, num_thresholds=4, newton_steps=2)


def random_ensemble(rng, a, k, d):
    e = empty_ensemble(a, k, 1)
    return e.replace(features=jnp.asarray(rng.integers(0, d, (a, k, 1)), jnp.int32),
                     thresholds=jnp.asarray(rng.standard_normal((a, k, 1)), jnp.float32),
                     signs=jnp.asarray(rng.choice([-1.0, 1.0], (a, k, 1)), jnp.float32),
                     cond_mask=jnp.ones((a, k, 1), bool),
                     weights=jnp.asarray(rng.standard_normal((a, k)), jnp.float32),
                     rule_mask=jnp.asarray(rng.uniform(size=(a, k)) < 0.8))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_batch_kl_matches_numpy_over_legal_actions(seed):
    rng = np.random.default_rng(seed)
    n, a, d = 50, 3, 4
    x = rng.standard_normal((n, d)).astype(np.float32)
    mask = rng.uniform(size=(n, a)) < 0.7
    mask[np.arange(n), rng.integers(0, a, n)] = True   # at least one legal action per state
    old_logits = np.where(mask, rng.standard_normal((n, a)), -np.inf)
    old_logp = old_logits - np.log(np.sum(np.exp(old_logits), axis=1, keepdims=True))
    ensemble = random_ensemble(rng, a, 4, d)
    batch = boosting.Batch(jnp.asarray(x), (jnp.zeros(n, jnp.int32), jnp.zeros(n), jnp.asarray(old_logp, jnp.float32),
                                            jnp.asarray(mask)), jnp.full(n, 1.0 / n), None)
    new_logp = np.asarray(log_probs(ensemble, jnp.asarray(x), jnp.asarray(mask)), np.float64)
    want = np.mean([sum(np.exp(old_logp[i, j]) * (old_logp[i, j] - new_logp[i, j]) for j in range(a) if mask[i, j])
                    for i in range(n)])
    assert float(batch_kl(batch, ensemble)) == pytest.approx(want, rel=1e-4, abs=1e-7)
    # the rule outputs handed in (as backtracking does for its step sizes) give the very same KL
    outputs = rule_outputs(ensemble, jnp.asarray(x))
    assert float(batch_kl(batch, ensemble, outputs)) == float(batch_kl(batch, ensemble))


@functools.cache
def metrics_of(max_kl, updates=10, refit=False):
    """Per-update metrics of one tiny CartPole run with this bound (each bound compiles once)."""
    config = NSACConfig(env="CartPole-v1", max_kl=max_kl, max_kl_refit=refit, **tiny_fields(updates, **FAST))
    return jax.tree.map(np.asarray, jax.jit(make_train(config))(jax.random.key(3)).metrics)


@pytest.mark.slow  # a training run, 37 s in a suite run beside two benchmarks: the group .ci/run runs with -m slow
def test_every_kept_replacement_is_within_the_bound():
    free = metrics_of(0.0)
    kl_of_kept = free["kl"][free["replacement_accepted"]]
    assert kl_of_kept.size >= 3, "the unbounded run should keep some replacements"
    bound = float(np.median(kl_of_kept))   # a bound some kept replacements of the free run exceed
    bounded = metrics_of(bound)
    assert np.all(bounded["kl"][bounded["replacement_accepted"]] <= bound)


@pytest.mark.slow  # ~16 s of training: the group .ci/run runs with -m slow
def test_with_max_kl_refit_every_update_is_within_the_bound():
    free = metrics_of(0.0)
    bound = float(np.median(free["kl"]))   # half of the free run's updates exceed it
    bounded = metrics_of(bound, refit=True)
    assert np.all(bounded["kl"] <= bound * (1 + 1e-5))
    assert np.any(bounded["kl"] > 0.5 * bound), "backtracking should not shrink every step to nothing"


@pytest.mark.slow
def test_a_bound_that_never_binds_changes_nothing():
    free, loose = metrics_of(0.0), metrics_of(1e6)
    for name in ("replacement_accepted", "rules_changed", "rules"):
        np.testing.assert_array_equal(free[name], loose[name])
    for name in ("kl", "actor_loss"):   # another compiled program: equal up to float reassociation
        np.testing.assert_allclose(free[name], loose[name], rtol=1e-5, atol=1e-8)


def test_max_kl_is_validated():
    with pytest.raises(ValueError, match="max_kl"):
        NSACConfig(max_kl=-0.1)
    with pytest.raises(ValueError, match="max_kl_refit"):
        NSACConfig(max_kl_refit="yes")


@pytest.mark.slow
def test_the_steps_rule_outputs_are_those_of_the_ensemble_it_keeps():
    """``Trainer.update``'s kl metric reuses ``StepInfo.outputs``: on every path of the actor step
    (growth, a replacement kept or refused, ``search_every``'s refit-only branch, the backtracking
    into ``max_kl`` and ``anchor_kl``, which changes only weights) they are the rule outputs of the
    ensemble the step returns, on its batch."""
    trainer = make_trainer(NSACConfig(**tiny_fields(10, **FAST, search_every=2, max_kl=0.01, max_kl_refit=True,
                                                    anchor_kl=0.05)))

    @jax.jit
    def step(state, index):
        rollout_key, critic_key = jax.random.split(state.key)
        _, traj, _, rolled = trainer.rollout(rollout_key, state)
        adv, rolled, _ = trainer.critic_update(critic_key, rolled, traj)
        stepped, info, batch, _ = trainer.actor_update(rolled, traj, adv, trainer.search_due(index))
        same = jnp.array_equal(info.outputs, rule_outputs(stepped.ensemble, batch.x))
        return same, info.accepted & jnp.any(info.full), trainer.update(state, None, index)[0]

    state, replaced = trainer.init(jax.random.key(0)), 0
    for index in range(10):
        same, kept, state = step(state, jnp.int32(index))
        assert bool(same), index
        replaced += int(kept)
    assert 0 < replaced < 8   # kept and refused replacements both among the 8 updates after growth
