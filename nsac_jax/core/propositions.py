"""Candidate threshold propositions ``x_j <= t`` and ``x_j >= t`` drawn from a batch.

Two modes, both jittable with static shapes:

* ``qcut_thresholds`` -- the OGB reference code's rule: per feature, the edges of
  ``pandas.qcut(x, 5)`` without the first (linear-interpolation quantiles at 0.2, 0.4, 0.6, 0.8,
  1.0); a feature with at most 5 distinct values uses every distinct value instead (``x <= v``
  for all but the largest, ``x >= v`` for all but the smallest).
* ``quantile_thresholds`` -- ``T`` interior quantiles at levels ``1/(T+1) .. T/(T+1)``, both
  directions (the RL default: cheap and stable under a changing batch).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from nsac_jax.util.sorting import sort_floats, sortable_keys

QCUT_BINS = 5


@struct.dataclass
class Propositions:
    """Candidate thresholds per feature.

    thresholds [d, T]; le_valid [d, T] bool (``x <= t`` is a candidate);
    ge_valid [d, T] bool (``x >= t`` is a candidate).
    """

    thresholds: jax.Array
    le_valid: jax.Array
    ge_valid: jax.Array


def _masked_sort(column: jax.Array, weight: jax.Array) -> jax.Array:
    """column [n] sorted, the samples with weight 0 replaced by the dtype's largest value (after
    every finite one)."""
    return sort_floats(jnp.where(weight > 0, column, jnp.finfo(column.dtype).max))


def _masked_quantiles(column: jax.Array, weight: jax.Array, levels: jax.Array) -> jax.Array:
    """Linear-interpolation quantiles of the samples with weight > 0. column [n] -> [L]."""
    return _sorted_quantiles(_masked_sort(column, weight), jnp.sum(weight > 0), levels)


def _sorted_quantiles(ordered: jax.Array, n_valid: jax.Array, levels: jax.Array) -> jax.Array:
    """Linear-interpolation quantiles of the first ``n_valid`` values of the sorted ``ordered`` [n] -> [L]."""
    pos = levels * (n_valid - 1).astype(ordered.dtype)
    lo = jnp.floor(pos).astype(jnp.int32)
    hi = jnp.minimum(lo + 1, jnp.maximum(n_valid - 1, 0))
    frac = pos - lo.astype(ordered.dtype)
    below, above = ordered[lo], ordered[hi]
    # numpy's lerp, bit for bit: from the nearer end, each product rounded before the sum (the
    # barrier keeps XLA from fusing them into an FMA, which rounds once)
    diff = above - below
    from_below, from_above = jax.lax.optimization_barrier((diff * frac, diff * (1 - frac)))
    return jnp.where(frac >= 0.5, above - from_above, below + from_below)


def _qcut_column(column: jax.Array, weight: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    # np.linspace(0, 1, QCUT_BINS + 1)[1:] exactly (0.6000000000000001, not 0.6, in float64)
    levels = jnp.asarray(np.linspace(0.0, 1.0, QCUT_BINS + 1)[1:], column.dtype)
    ordered = _masked_sort(column, weight)
    edges = _sorted_quantiles(ordered, jnp.sum(weight > 0), levels)
    big = jnp.finfo(column.dtype).max
    # the first QCUT_BINS + 1 distinct values, as jnp.unique(size=..., fill_value=big) gives them (but
    # subnormals kept apart from 0, as np.unique does), from the one sort: a value differs from the one
    # before by its sort key (NaNs one value, as there)
    keys = sortable_keys(ordered)
    first = jnp.concatenate([jnp.ones(1, bool), keys[1:] != keys[:-1]])
    (starts,) = jnp.nonzero(first, size=QCUT_BINS + 1, fill_value=0)
    distinct = jnp.where(jnp.arange(QCUT_BINS + 1) < jnp.sum(first), ordered[starts], big)
    is_value = distinct < big
    n_distinct = jnp.sum(is_value)
    few = n_distinct <= QCUT_BINS
    values = distinct[:QCUT_BINS]
    index = jnp.arange(QCUT_BINS)
    thresholds = jnp.where(few, values, edges)
    le_valid = jnp.where(few, index < n_distinct - 1, True)
    ge_valid = jnp.where(few, (index > 0) & (index < n_distinct), True)
    return thresholds, le_valid, ge_valid


def qcut_thresholds(x: jax.Array, weight: jax.Array | None = None) -> Propositions:
    """The reference code's propositions. x [n, d], weight [n] (0 = ignore) -> T = 5."""
    if weight is None:
        weight = jnp.ones(x.shape[0], x.dtype)
    thresholds, le_valid, ge_valid = jax.vmap(_qcut_column, in_axes=(1, None))(x, weight)
    return Propositions(thresholds, le_valid, ge_valid)


def quantile_thresholds(x: jax.Array, num_thresholds: int, weight: jax.Array | None = None) -> Propositions:
    """``num_thresholds`` interior quantiles per feature. x [n, d], weight [n] -> T = num_thresholds."""
    levels = jnp.asarray(np.arange(1, num_thresholds + 1) / (num_thresholds + 1), x.dtype)
    weight = jnp.ones(x.shape[0], x.dtype) if weight is None else weight
    thresholds = jax.vmap(_masked_quantiles, in_axes=(1, None, None))(x, weight, levels)
    valid = jnp.ones(thresholds.shape, bool)
    return Propositions(thresholds, valid, valid)


def restrict(props: Propositions, allowed: jax.Array) -> Propositions:
    """Only features with ``allowed`` [d] true stay candidates (thresholds unchanged)."""
    allowed = jnp.asarray(allowed, bool)[:, None]
    return props.replace(le_valid=props.le_valid & allowed, ge_valid=props.ge_valid & allowed)
