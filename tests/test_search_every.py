"""``search_every``: the rule search (growth, or a replacement tried) runs on each of the first
``growth_updates`` updates and on every ``search_every``-th after; an update between is the refit
alone, which is what a step whose replacement is refused returns. Checked against the trainer that
searches every update, with ``replacement`` off as the refit reference; over a whole run (rules
change only on the updates due); and ``run``'s unbatched update index against the batched
``state.update`` the update falls back to."""

import jax
import numpy as np
import pytest
from conftest import tiny_fields
from jaxpr_primitives import primitive_counts

from nsac_jax.learning.config import NSACConfig
from nsac_jax.learning.nsac import make_trainer
from nsac_jax.running.runner import run_training, seed_keys

# 2 rules per action: full after 2 updates; CartPole's preset bounds replacements and refits by max_kl
FAST = dict(num_rules=2, critic_epochs=1, critic_minibatches=2, num_thresholds=4, newton_steps=2)
RULES = ("features", "thresholds", "signs", "cond_mask", "rule_mask")


def trainer(updates=8, **overrides):
    return make_trainer(NSACConfig(env="CartPole-v1", **tiny_fields(updates, **{**FAST, **overrides})))


def assert_same_step(got, want, rtol=1e-5):
    """The same rules, and weights equal to float32 rounding (two programs: XLA fuses them apart)."""
    for name in RULES:
        np.testing.assert_array_equal(np.asarray(getattr(got, name)), np.asarray(getattr(want, name)), err_msg=name)
    np.testing.assert_allclose(np.asarray(got.weights), np.asarray(want.weights), rtol=rtol, atol=1e-6)


# each variant compiles three trainers' updates (about 30 s): the slow group, which .ci/run runs with -m slow
@pytest.mark.parametrize("step_validation, bounds", [
    pytest.param("off", {}, marks=pytest.mark.slow),   # CartPole's preset: max_kl 0.01, refits backtracked into it
    pytest.param("off", {"max_kl": 0.0, "max_kl_refit": False},   # unbounded: the due updates' replacements are kept
                 marks=pytest.mark.slow),
    pytest.param("halves", {"max_kl": 0.0, "max_kl_refit": False}, marks=pytest.mark.slow),
])
def test_update_is_the_full_step_when_due_and_the_refit_alone_between(step_validation, bounds):
    every = trainer(search_every=3, step_validation=step_validation, **bounds)
    always = trainer(step_validation=step_validation, **bounds)
    refit_only = trainer(replacement=False, step_validation=step_validation, **bounds)
    assert every.growth_updates == 2
    state = every.init(jax.random.key(0))   # due updates with replacements kept and refused (unbounded variant)
    step = jax.jit(always.update)
    for _ in range(8):   # full ensembles
        state, _ = step(state)
    assert bool(np.all(state.ensemble.rule_mask))
    update, kept = jax.jit(every.update), 0
    for index in range(8, 26):
        reference = always if (index - 2) % 3 == 0 else refit_only
        assert bool(every.search_due(index)) == (reference is always)
        got, metrics = update(state, None, index)
        want, want_metrics = jax.jit(reference.update)(state)
        assert_same_step(got.ensemble, want.ensemble)
        if reference is refit_only:
            assert not bool(metrics["replacement_accepted"]) and int(metrics["rules_changed"]) == 0
            for name in RULES:   # the refit keeps every rule
                np.testing.assert_array_equal(np.asarray(getattr(got.ensemble, name)),
                                              np.asarray(getattr(state.ensemble, name)))
        else:
            assert bool(metrics["replacement_accepted"]) == bool(want_metrics["replacement_accepted"])
            kept += int(metrics["rules_changed"]) > 0
        state = got
    if not bounds:
        return
    assert kept > 0   # a due update replaced a rule, which the refit alone cannot: the two branches differ


def test_the_search_is_a_real_branch_under_vmap_only_with_the_unbatched_index():
    every, always = trainer(search_every=3), trainer()
    state = jax.vmap(every.init)(seed_keys(0, 2))

    def traced(tr, first):
        return set(primitive_counts(jax.make_jaxpr(jax.vmap(lambda s: tr.run(s, 2, None, first)))(state).jaxpr))

    assert "cond" in traced(every, 0)
    assert "cond" not in traced(every, None)   # from the batched state.update: both branches, then a select
    assert "cond" not in traced(always, 0)


def test_growth_updates_count_the_free_slots():
    assert trainer(num_rules=5).growth_updates == 5
    assert trainer(num_rules=5, intercept=True).growth_updates == 4   # slot 0 holds the intercept from the start
    t = trainer(num_rules=5, search_every=4)
    assert [bool(t.search_due(i)) for i in range(14)] == [True] * 6 + [False, False, False, True] * 2
    assert trainer(num_rules=5).search_due(7) is None   # search_every = 1: no branch at all


@pytest.mark.parametrize("bad", [0, -2, 1.5, True])
def test_search_every_is_validated(bad):
    with pytest.raises(ValueError, match=r"search_every: expected an integer in \[1, 10000\]"):
        NSACConfig(env="CartPole-v1", search_every=bad)
    with pytest.raises(ValueError, match='search_every: expected 1 with step_validation "next"'):
        NSACConfig(env="CartPole-v1", search_every=2, step_validation="next")


@pytest.mark.slow  # a 3-seed run and two 8-update programs, 40 s
def test_rules_change_only_on_due_updates_and_the_unbatched_index_matches_the_batched_one():
    config = NSACConfig(env="CartPole-v1", search_every=3, **tiny_fields(14, **FAST))
    outcome = run_training(config, 3, 0, log=lambda m: None)
    changed = np.asarray(outcome.metrics["rules_changed"])   # [seeds, updates]
    due = np.array([bool(outcome.trainer.search_due(i)) for i in range(14)])
    assert np.all(changed[:, ~due] == 0)
    assert np.any(changed[:, due & (np.arange(14) >= 2)] > 0)   # replacements are tried and some kept
    # run's unbatched index (a real branch) against the batched state.update (both branches, selected)
    tr = outcome.trainer
    state = jax.jit(jax.vmap(tr.init))(seed_keys(0, 2))
    unbatched, m1 = jax.jit(jax.vmap(lambda s: tr.run(s, 8, None, 0)))(state)
    batched, m2 = jax.jit(jax.vmap(lambda s: tr.run(s, 8)))(state)
    assert_same_step(unbatched.ensemble, batched.ensemble, rtol=1e-3)   # 8 updates: rounding carried through
    np.testing.assert_array_equal(np.asarray(m1["rules_changed"]), np.asarray(m2["rules_changed"]))
