"""Sorting floats through order-preserving integer keys.

``jnp.sort`` on floats compares with a total-order comparator that converts both operands to
integers at every comparison; on XLA's CPU backend that made a float sort 5x slower than the
same sort of int32 (``[8, 4, 1024]``: 5.7 ms against 1.1 ms). Converting once, sorting the
integers and converting back gives the same values (but for the zero and NaN below): the bit
pattern of a float read as a signed integer is already ordered for non-negative floats, and a
negative float's is ordered once its bits other than the sign are flipped (that map is its own
inverse). As in ``jnp.sort``, NaNs go last and ``-0.0`` ties with ``0.0``; unlike it, the
result holds one zero (``0.0``) and one NaN (where ``jnp.sort`` returns the input's own bits).
Not differentiable: the bit casts have a zero gradient (``core.trees.entmax15``, which uses it,
has a VJP of its own). The keys are made with integer operations only: XLA's CPU code flushes
subnormal floats to zero in float comparisons, which would merge them with 0 (``jnp.sort``
itself misorders them, e.g. -1.4e-45 after 1e-38; these keys keep numpy's order).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

_INT_OF = {jnp.dtype(jnp.float16): jnp.int16, jnp.dtype(jnp.bfloat16): jnp.int16,
           jnp.dtype(jnp.float32): jnp.int32, jnp.dtype(jnp.float64): jnp.int64}


def _flip_negatives(bits: jax.Array) -> jax.Array:
    """The order-preserving map between a float's bits (as a signed int) and its key, both ways."""
    magnitude = jnp.iinfo(bits.dtype).max
    return jnp.where(bits < 0, bits ^ magnitude, bits)


def sortable_keys(x: jax.Array) -> jax.Array:
    """Signed integers of ``x``'s width [...] ordered as ``x`` is (every NaN the largest key,
    ``-0.0`` and ``0.0`` the key 0)."""
    if x.dtype not in _INT_OF:
        raise TypeError(f"sortable_keys: expected float16, bfloat16, float32 or float64, got {x.dtype}")
    bits = jax.lax.bitcast_convert_type(x, _INT_OF[x.dtype])
    largest = jnp.iinfo(bits.dtype).max
    magnitude = bits & largest
    infinity = jax.lax.bitcast_convert_type(jnp.asarray(jnp.inf, x.dtype), bits.dtype)
    keys = _flip_negatives(jnp.where(magnitude == 0, jnp.zeros_like(bits), bits))
    return jnp.where(magnitude > infinity, largest, keys)


def from_keys(keys: jax.Array, dtype) -> jax.Array:
    """The floats of ``dtype`` whose :func:`sortable_keys` are ``keys``."""
    return jax.lax.bitcast_convert_type(_flip_negatives(keys), dtype)


def sort_floats(x: jax.Array, axis: int = -1) -> jax.Array:
    """``jnp.sort(x, axis)`` for a float array, by sorting its integer keys (module docstring)."""
    return from_keys(jnp.sort(sortable_keys(x), axis=axis), x.dtype)
