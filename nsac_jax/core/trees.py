"""Axis-aligned decision trees of fixed depth ``D`` as dense arrays, and the two differentiable
trees that learn them: GradTree (SYMPOL's actor) and the soft decision tree (D-SDT's actor).

**Layout.** Nodes are in heap order: internal node ``i`` (``I = 2^D - 1`` of them) has children
``2i + 1`` (left) and ``2i + 2`` (right); heap index ``I + l`` is leaf ``l`` (``L = 2^D`` leaves,
numbered left to right). A :class:`HardTree` holds ``feature [I]`` (int32), ``threshold [I]``
(float32) and ``leaf_logits [L, A]``; a state ``x`` goes left at node ``i`` when
``x[feature[i]] <= threshold[i]`` and right otherwise, and the tree's logits are those of the
leaf it reaches (greedy action: their arg-max, lowest index on ties).

**GradTree** (Marton et al., AAAI 2024; SYMPOL, ICLR 2025) learns a hard tree directly. Its
parameters are ``split_logits [I, d]``, ``split_values [I, d]`` (one threshold per node and
feature) and ``leaf_logits [L, A]``. The split feature is the one-hot arg-max of the split
logits, with the gradient of ``entmax15`` (straight-through); the threshold is the split value
it selects; the node's decision is ``x_f <= t`` with the gradient of ``(softsign(t - x_f) + 1) / 2``
(straight-through). A leaf's weight is the product of the decisions on its path, so the
forward pass is exactly the hard tree and the backward pass the surrogate's.

**Soft decision tree** (Silva et al., AISTATS 2020), in the form the SYMPOL authors run as their
D-SDT baseline (their ``sdt.py``): node ``i`` weighs the features by ``beta_i = entmax15(w_i / T)``
(sparse, non-negative, summing to 1) and sends ``x`` right with probability
``entmoid15((beta_i . x - b_i) / T)`` at temperature ``T``; the logits are the leaves' logits
mixed by path probabilities. :func:`crisp_soft_tree` discretises it as D-SDT does: each node keeps
only its heaviest feature ``j``, threshold ``b_i / beta_ij``; leaves keep their logits (greedy:
arg-max). Because every ``beta_i`` is a distribution, often one-hot, the discretisation drops
far less than it would from unconstrained linear splits.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from nsac_jax.util.sorting import sort_floats


@struct.dataclass
class HardTree:
    """A hard tree of depth D: ``feature [I]`` int32, ``threshold [I]`` float32, ``leaf_logits [L, A]``."""

    feature: jax.Array
    threshold: jax.Array
    leaf_logits: jax.Array


def depth_of(num_internal: int) -> int:
    """D from I = 2^D - 1 (ValueError if I is not of that form)."""
    depth = int(num_internal + 1).bit_length() - 1
    if depth < 1 or 2**depth - 1 != num_internal:
        raise ValueError(f"a dense tree has 2^D - 1 internal nodes (D >= 1), got {num_internal}")
    return depth


def path_tables(depth: int) -> tuple[np.ndarray, np.ndarray]:
    """For every leaf l [L] and level k [D]: the internal node on its path (``nodes [L, D]``
    int32) and whether the path goes right there (``right [L, D]`` bool)."""
    leaves = np.arange(2**depth)[:, None]
    level = np.arange(depth)[None, :]
    nodes = 2**level - 1 + leaves // 2 ** (depth - level)
    right = (leaves // 2 ** (depth - level - 1)) % 2 == 1
    return nodes.astype(np.int32), right


def leaf_index(tree: HardTree, obs: jax.Array) -> jax.Array:
    """The leaf each state reaches: obs [N, d] -> [N] int32 (exact float32 comparisons)."""
    depth = depth_of(tree.feature.shape[0])
    node = jnp.zeros(obs.shape[0], jnp.int32)
    for _ in range(depth):
        value = jnp.take_along_axis(obs, tree.feature[node][:, None], axis=1)[:, 0]
        node = 2 * node + 1 + (value > tree.threshold[node]).astype(jnp.int32)
    return node - (2**depth - 1)


def hard_logits(tree: HardTree, obs: jax.Array) -> jax.Array:
    """Logits of the leaf each state reaches: obs [N, d] -> [N, A]."""
    return tree.leaf_logits[leaf_index(tree, obs)]


def greedy(tree: HardTree, obs: jax.Array, mask: jax.Array | None = None) -> jax.Array:
    """Arg-max of the reached leaf's logits over the legal actions (``mask`` [N, A], None: all;
    lowest index on ties): obs [N, d] -> [N] int32."""
    logits = hard_logits(tree, obs)
    return jnp.argmax(logits if mask is None else jnp.where(mask, logits, -jnp.inf), axis=-1).astype(jnp.int32)


def straight_through(hard: jax.Array, soft: jax.Array) -> jax.Array:
    """``hard`` in the forward pass, the gradient of ``soft`` in the backward pass."""
    return soft + jax.lax.stop_gradient(hard - soft)


@jax.custom_vjp
def entmax15(z: jax.Array) -> jax.Array:
    """1.5-entmax over the last axis (Peters et al., 2019), exact by sorting: ``p_i = [z_i / 2 -
    tau]_+^2`` with ``tau`` such that the p sum to 1. [..., n] -> [..., n]. Its gradient is the
    closed form ``dz = g s - s sum(g s) / sum(s)`` with ``s = sqrt(p)`` (finite where autodiff of
    the sort-based formula's ``sqrt`` is not)."""
    z = z / 2.0
    z = z - jnp.max(z, axis=-1, keepdims=True)
    zs = -sort_floats(-z)
    k = jnp.arange(1, z.shape[-1] + 1, dtype=z.dtype)
    mean = jnp.cumsum(zs, axis=-1) / k
    mean_sq = jnp.cumsum(zs**2, axis=-1) / k
    delta = (1.0 - k * (mean_sq - mean**2)) / k
    tau = mean - jnp.sqrt(jnp.maximum(delta, 0.0))
    support = jnp.sum(tau <= zs, axis=-1, keepdims=True)
    tau_star = jnp.take_along_axis(tau, support - 1, axis=-1)
    return jnp.maximum(z - tau_star, 0.0) ** 2


def _entmax15_fwd(z):
    p = entmax15(z)
    return p, jnp.sqrt(p)


def _entmax15_bwd(s, g):
    gs = g * s
    return (gs - s * jnp.sum(gs, axis=-1, keepdims=True) / jnp.sum(s, axis=-1, keepdims=True),)


entmax15.defvjp(_entmax15_fwd, _entmax15_bwd)


def _path_weights(go_right: jax.Array, depth: int) -> jax.Array:
    """Per-leaf weight = product over its path of the node outcomes: go_right [N, I] -> [N, L]."""
    nodes, right = path_tables(depth)
    at = go_right[:, nodes]  # [N, L, D]
    return jnp.prod(jnp.where(right, at, 1.0 - at), axis=-1)


# ------------------------------------------------------------------------------------------
# GradTree


def init_gradtree(key: jax.Array, depth: int, obs_dim: int, num_actions: int, scale: float = 0.05) -> dict:
    """GradTree parameters drawn from N(0, scale^2), as SYMPOL initialises them:
    ``split_logits [I, d]``, ``split_values [I, d]``, ``leaf_logits [L, A]``."""
    k1, k2, k3 = jax.random.split(key, 3)
    internal = 2**depth - 1
    return {
        "split_logits": scale * jax.random.normal(k1, (internal, obs_dim)),
        "split_values": scale * jax.random.normal(k2, (internal, obs_dim)),
        "leaf_logits": scale * jax.random.normal(k3, (internal + 1, num_actions)),
    }


def gradtree_hard(params: dict) -> HardTree:
    """The hard tree a GradTree's parameters encode."""
    feature = jnp.argmax(params["split_logits"], axis=-1).astype(jnp.int32)
    threshold = jnp.take_along_axis(params["split_values"], feature[:, None], axis=-1)[:, 0]
    return HardTree(feature, threshold, params["leaf_logits"])


def gradtree_logits(params: dict, obs: jax.Array) -> jax.Array:
    """GradTree forward pass: obs [N, d] -> logits [N, A], equal to ``hard_logits`` of
    :func:`gradtree_hard` (up to float rounding of the straight-through sums), with the
    straight-through gradients of the module docstring."""
    split_logits = params["split_logits"]
    internal = split_logits.shape[0]
    depth = depth_of(internal)
    hard = gradtree_hard(params)
    one_hot = jax.nn.one_hot(hard.feature, split_logits.shape[-1], dtype=obs.dtype)
    select = straight_through(one_hot, entmax15(split_logits))  # [I, d]
    threshold = jnp.sum(select * params["split_values"], axis=-1)  # [I]
    value = obs @ select.T  # [N, I]
    soft_right = 1.0 - (jax.nn.soft_sign(threshold - value) + 1.0) / 2.0
    hard_right = (obs[:, hard.feature] > hard.threshold).astype(obs.dtype)
    weights = _path_weights(straight_through(hard_right, soft_right), depth)
    return weights @ params["leaf_logits"]


# ------------------------------------------------------------------------------------------
# Soft decision tree (D-SDT)


def init_soft_tree(key: jax.Array, depth: int, obs_dim: int, num_actions: int, scale: float = 0.1) -> dict:
    """Soft-tree parameters, drawn as the SYMPOL authors' D-SDT draws them: ``weights [I, d]`` (each
    node's feature logits) and ``leaf_logits [L, A]`` ~ N(0, scale^2), ``bias [I]`` ~ N(0, 1)."""
    k1, k2, k3 = jax.random.split(key, 3)
    internal = 2**depth - 1
    return {
        "weights": scale * jax.random.normal(k1, (internal, obs_dim)),
        "bias": jax.random.normal(k2, (internal,)),
        "leaf_logits": scale * jax.random.normal(k3, (internal + 1, num_actions)),
    }


def soft_tree_features(params: dict, temperature: float) -> jax.Array:
    """Each node's feature weights, ``entmax15(weights / temperature)``: sparse, non-negative,
    summing to 1 over the features. [I, d]."""
    return entmax15(params["weights"] / temperature)


def entmoid15(x: jax.Array) -> jax.Array:
    """The two-class 1.5-entmax ``entmax15([x, 0])[0]``: a sigmoid that reaches exactly 0 below
    x = -2 and 1 above x = 2. [...] -> [...]."""
    return entmax15(jnp.stack([x, jnp.zeros_like(x)], axis=-1))[..., 0]


def soft_tree_logits(params: dict, obs: jax.Array, temperature: float = 1.0) -> jax.Array:
    """The soft tree's logits, the path-probability mixture of the leaves' logits: obs [N, d] ->
    [N, A]; node i goes right with ``entmoid15((x . beta_i - bias_i) / temperature)`` for the
    feature weights ``beta`` of :func:`soft_tree_features`."""
    depth = depth_of(params["bias"].shape[0])
    value = obs @ soft_tree_features(params, temperature).T - params["bias"]  # [N, I]
    return _path_weights(entmoid15(value / temperature), depth) @ params["leaf_logits"]


def crisp_soft_tree(params: dict, temperature: float = 1.0) -> HardTree:
    """D-SDT's discretisation of a soft tree into a hard tree (module docstring): node i tests its
    heaviest feature j (largest ``beta_ij``, at least 1/d) against ``bias_i / beta_ij``, where its
    soft split is at one half when the other weights are dropped; leaves keep their logits."""
    beta = soft_tree_features(params, temperature)
    feature = jnp.argmax(beta, axis=-1).astype(jnp.int32)
    weight = jnp.take_along_axis(beta, feature[:, None], axis=-1)[:, 0]
    return HardTree(feature, (params["bias"] / weight).astype(jnp.float32), params["leaf_logits"])
