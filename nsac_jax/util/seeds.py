"""Integer seeds -> PRNG keys, refusing the seeds whose streams would repeat others'.

``jax.random.key`` keeps 32 bits of its seed (without x64), so seed ``2**32 + 5`` would run seed
5's stream, and ``2**64`` raises an ``OverflowError`` deep in jax. Every user-facing seed (``nsac
train --seed``, ``eval``, ``rules``, ``prune``, ``imitate``, and the functions behind them) goes
through :func:`seed_key` or :func:`check_seed`.
"""

from __future__ import annotations

import jax
import numpy as np

MAX_SEED = 2**32 - 1


def check_seed(seed, name: str = "seed") -> int:
    """``seed`` as an int, or ``ValueError`` naming ``name`` unless it is an integer in [0, MAX_SEED]."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed <= MAX_SEED:
        raise ValueError(f"{name}: expected an integer in [0, {MAX_SEED}] (a 32-bit seed: a larger one would "
                         f"repeat a smaller one's stream), got {seed!r}")
    return int(seed)


def seed_key(seed, name: str = "seed") -> jax.Array:
    """The PRNG key of a checked ``seed`` (:func:`check_seed`)."""
    return jax.random.key(check_seed(seed, name))
