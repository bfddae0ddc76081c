"""Count-based exploration bonus on discretised states, added to the reward the critic learns.

A state's cell is ``floor(obs / bin_width)`` per feature (integer observations, e.g. Postman's,
are their own cells at ``bin_width = 1``), hashed by 32-bit FNV-1a into ``B`` buckets (distinct
cells may share a bucket). Each update first adds the rollout's reached states (``next_obs``)
to the running counts ``n``, then gives each transition the bonus ``coef / sqrt(n(next_obs))``
(so ``n >= 1``): rarely reached states, such as Postman's after a first pickup, pay more than
the ones every episode walks through.

With ``actions`` given, the counted cell is the pair (state cell, action) and the bonus goes to
the transition that took the action, ``coef / sqrt(n(obs, action))`` (MBIE-EB's bonus, Strehl &
Littman 2008): an action rarely tried in a state pays until it has been tried there about
``(coef / penalty)^2`` times, which is what a tabular learner's optimistic start does. A state
bonus cannot do this on Postman: a pickup tried on the wrong cell reaches a state already counted,
so the -10 is all it learns, and every pickup is suppressed before one succeeds.

A bonus that never ends keeps paying for pairs the greedy path seldom takes, so the policy learns
the reward plus the bonus, not the reward. ``bonus_scale`` anneals it: full until a fraction of
the run, then linearly to 0 at the last update.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from nsac_jax.util.hashing import fnv1a


def cell_bucket(obs: jax.Array, bin_width: float, buckets: int, actions: jax.Array | None = None) -> jax.Array:
    """Bucket of each observation's cell, or of each (cell, action) pair: obs [..., d] float,
    actions [...] int or None -> [...] int32 in ``[0, buckets)`` (the pair's codes are the cell's
    followed by the action)."""
    codes = jnp.floor(obs / bin_width).astype(jnp.int32)
    if actions is not None:
        codes = jnp.concatenate([codes, actions[..., None].astype(jnp.int32)], axis=-1)
    return (fnv1a(codes) % jnp.uint32(buckets)).astype(jnp.int32)


def count_bonus(counts: jax.Array, obs: jax.Array, coef: float | jax.Array, bin_width: float,
                actions: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
    """Add the rollout's cells (or (cell, action) pairs) to the counts, then their bonus.

    counts [B] float32, obs [S, E, d] (the reached states, or with ``actions`` [S, E] the states
    the actions were taken in) -> (counts [B], bonus [S, E] = coef / sqrt(n), with ``n`` the count
    after this rollout's cells were added)."""
    bucket = cell_bucket(obs, bin_width, counts.shape[0], actions)
    counts = counts.at[bucket.reshape(-1)].add(1.0)
    return counts, coef / jnp.sqrt(counts[bucket])


def bonus_scale(update: jax.Array, num_updates: int, decay_from: float) -> jax.Array:
    """The bonus's factor at ``update`` (0-based) of ``num_updates``: 1 until the fraction
    ``decay_from`` of the updates, then linearly down to 0 at the last update,
    ``clip((1 - (update + 1) / num_updates) / (1 - decay_from), 0, 1)``; always 1 with
    ``decay_from = 1``."""
    if decay_from >= 1.0:
        return jnp.ones((), jnp.float32)
    left = (num_updates - 1 - update) / num_updates  # one rounding: 1 - (update + 1) / n loses digits near 1
    return jnp.clip(left / (1.0 - decay_from), 0.0, 1.0).astype(jnp.float32)
