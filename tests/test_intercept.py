"""The actor's intercept: slot 0 of every action holds the rule "always" from the start and is
never replaced, so no state is left with every logit 0 (greedy: action 0 by the tie rule)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nsac_jax.core import boosting
from nsac_jax.core.rules import empty_ensemble
from nsac_jax.learning.config import NSACConfig
from nsac_jax.learning.nsac import make_trainer

FAST = dict(critic_epochs=1, critic_minibatches=2, num_thresholds=4, newton_steps=2)


def test_fixed_slots_are_never_chosen_for_replacement():
    # full ensembles [A=2, K=3]; slot 0 is the weakest of action 0 and of the shared basis
    ens = empty_ensemble(2, 3, 2).replace(rule_mask=jnp.ones((2, 3), bool),
                                          weights=jnp.array([[0.01, 0.5, 0.2], [0.3, 0.1, 0.9]]))
    slots, full = boosting.select_slots(ens)
    assert slots.tolist() == [0, 1] and full.tolist() == [True, True]
    assert boosting.select_slots(ens, fixed_slots=1)[0].tolist() == [2, 1]
    assert boosting.select_slots(ens, shared=True)[0].tolist() == [0, 0]  # ||W[:, k]||: 0.30, 0.51, 0.92
    assert boosting.select_slots(ens, shared=True, fixed_slots=1)[0].tolist() == [1, 1]
    # free slots are filled first either way
    partial = ens.replace(rule_mask=ens.rule_mask.at[:, 2].set(False))
    assert boosting.select_slots(partial, fixed_slots=1)[0].tolist() == [2, 2]


@pytest.mark.parametrize("basis", ["per_action", "shared"])
def test_the_intercept_starts_in_slot_0_and_survives_replacement(tiny, basis):
    config = NSACConfig(env="CartPole-v1", intercept=True, rule_basis=basis, **tiny(8, **{**FAST, "num_rules": 2}))
    trainer = make_trainer(config)
    state = trainer.init(jax.random.key(0))
    ens = state.ensemble
    assert np.asarray(ens.rule_mask).tolist() == [[True, False], [True, False]]
    assert not np.asarray(ens.cond_mask[:, 0]).any()
    update = jax.jit(trainer.update)
    replaced = 0
    for _ in range(8):
        state, metrics = update(state)
        replaced += int(metrics["replacement_accepted"])
        ens = state.ensemble
        assert np.asarray(ens.rule_mask[:, 0]).all() and not np.asarray(ens.cond_mask[:, 0]).any()
    assert replaced > 0  # slot 1 was swapped at least once while slot 0 stayed


def test_intercept_is_validated():
    with pytest.raises(ValueError, match="intercept"):
        make_trainer(NSACConfig(intercept=True, num_rules=1))
    with pytest.raises(ValueError, match="intercept"):
        make_trainer(NSACConfig(intercept=1))
    with pytest.raises(ValueError, match="intercept"):
        make_trainer(NSACConfig(env="HVAC-1Zone-v0", intercept=True,
                                init_policy="benchmarks/results/hvac_policies/HVAC-1Zone-v0_rbc.json"))
