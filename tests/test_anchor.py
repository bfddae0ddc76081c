"""``anchor_kl``: the KL to the start policy against a numpy reference, and training whose every
update stays within it on the rollout and on the reservoir of every state seen, however many
steps are taken, where the same run without it moves further."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import tiny_fields
from test_replacement_bound import random_ensemble
from test_step_validation import random_batch

from nsac_jax.core.rules import log_probs
from nsac_jax.learning.config import NSACConfig
from nsac_jax.learning.nsac import batch_kl, from_policy, make_trainer
from nsac_jax.learning.reservoir import trust_batch


@pytest.mark.parametrize("seed", range(4))
def test_from_policy_measures_the_kl_from_that_policy(seed):
    rng = np.random.default_rng(seed)
    rollout, start, new = (random_ensemble(rng, 3, 4, 5) for _ in range(3))
    batch, _, _, _ = random_batch(rng, 50, 3, 5, rollout)
    mask = np.asarray(batch.targets[3])
    p = np.exp(np.asarray(log_probs(start, batch.x, jnp.asarray(mask))))
    q = np.exp(np.asarray(log_probs(new, batch.x, jnp.asarray(mask))))
    legal = mask & (p > 0)
    want = np.mean(np.sum(np.where(legal, p * (np.log(np.where(legal, p, 1)) - np.log(np.where(legal, q, 1))), 0),
                          axis=1))
    assert float(batch_kl(from_policy(batch, start), new)) == pytest.approx(want, rel=1e-4, abs=1e-7)


def test_anchor_kl_is_checked():
    with pytest.raises(ValueError, match="anchor_kl"):
        NSACConfig(env="CartPole-v1", anchor_kl=-0.1).validate()
    NSACConfig(env="CartPole-v1", anchor_kl=0.05, trust_states=64).validate()   # no max_kl needed


def kl_to_start(anchor_kl, updates=10):
    """Per update, on the reservoir after the step (every state seen, this rollout's included):
    the KL from the start policy of the policy before the step and after it, and the update's
    ``anchor_kl`` metric (None without the anchor)."""
    config = NSACConfig(env="CartPole-v1", anchor_kl=anchor_kl, trust_states=512, max_kl=1.0 if not anchor_kl else 0.0,
                        **tiny_fields(8, num_rules=3))
    trainer = make_trainer(config)
    state = trainer.init(jax.random.key(3))
    start, update = state.ensemble, jax.jit(trainer.update)
    out = []
    for _ in range(updates):
        before = state.ensemble
        state, metrics = update(state)
        seen = trust_batch(state.reservoir, start)
        out.append((float(batch_kl(seen, before)), float(batch_kl(seen, state.ensemble)),
                    float(metrics["anchor_kl"]) if anchor_kl else None))
    return out


@pytest.mark.slow  # a training run, 48 s in a suite run beside two benchmarks: the group .ci/run runs with -m slow
def test_every_update_stays_within_anchor_kl_of_the_start_policy():
    anchor_kl = 0.005
    bounded = kl_to_start(anchor_kl)
    for before, after, reported in bounded:
        # within the bound, or, where the new states put the old policy beyond it, no further
        assert after <= max(anchor_kl, before) * (1 + 1e-4) + 1e-7
        assert reported >= after * (1 - 1e-4)   # the metric is the largest bounded KL
    assert max(after for _, after, _ in bounded) > 0.3 * anchor_kl, "the bound should let the policy move"
    free = kl_to_start(0.0)
    assert max(after for _, after, _ in free) > 2 * max(after for _, after, _ in bounded), \
        "without the anchor the same run moves further"
