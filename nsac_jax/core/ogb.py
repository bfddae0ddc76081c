"""Orthogonal Gradient Boosting rule search (Yang, Le Bodic, Kamp and Boley, AISTATS 2024).

For a gradient ``g [n]`` and the current rules' outputs, the best new rule maximises
``|g_perp . q| / (||q_perp|| + eps)``, ``_perp`` meaning projected off the span of the current
rules' outputs (held as an orthonormal basis ``B [n, K]``). For binary ``q``,
``||q_perp||^2 = |q| - ||B^T q||^2`` and ``g_perp . q = sum_{i in q} g_perp_i``, so every
threshold of one (feature, direction) is scored by one sorted prefix sweep of cumulative sums.

**Several outputs, one rule (a shared rule basis).** When one new rule ``q`` enters every output
``a = 1..A`` (with its own weight ``v_a``) and the current rules are shared too, the gradient is
a matrix ``G [n, A]`` (a column per output) and the objective is
``||G_perp^T q|| / (||q_perp|| + eps)`` (Euclidean norm over the ``A`` outputs). Derivation: OGB
picks the rule whose orthogonal part best fits the residual gradient, i.e. that most reduces
``min_v ||G_perp - q_perp v^T||_F^2`` (``v [A]``). That minimum is at
``v = G_perp^T q_perp / ||q_perp||^2``, where the reduction from ``||G_perp||_F^2`` is
``sum_a (g_a_perp . q_perp)^2 / ||q_perp||^2 = ||G_perp^T q||^2 / ||q_perp||^2``, because every
column of ``G_perp`` is orthogonal to the shared span, so ``G_perp^T q_perp = G_perp^T q``. Its
square root, with ``eps`` added to the denominator, is the objective; with ``A = 1`` it is
exactly ``|g_perp . q| / (||q_perp|| + eps)`` (the single-output code path computes ``|.|``, not
``sqrt((.)^2)``). Its statistics are the per-column sums ``sum_{i in q} G_perp[i, :]``: the
prefix sweep runs over ``A`` gradient columns instead of one.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from nsac_jax.core.propositions import Propositions


def span_tolerance(dtype) -> float:
    """Relative tolerance below which an orthogonal residual counts as 0 (the reference's rule)."""
    return float(np.sqrt(32.0 * np.finfo(dtype).eps))


@struct.dataclass
class Conjunction:
    """One rule's conditions: features/thresholds/signs/cond_mask [C] and its score."""

    features: jax.Array
    thresholds: jax.Array
    signs: jax.Array
    cond_mask: jax.Array
    score: jax.Array


def orthonormal_basis(outputs: jax.Array, mask: jax.Array, weight: jax.Array) -> jax.Array:
    """Orthonormal basis of the used columns of ``outputs`` by Gram-Schmidt, twice.

    outputs [n, K]; mask [K] bool; weight [n] (0 drops a sample) -> B [n, K], columns of unused
    or linearly dependent rules are 0. Only whether a weight is positive matters: the basis spans
    the 0/1 rule outputs on the kept samples, as ``||q_perp||^2 = |q| - ||B^T q||^2`` requires.
    """
    q = outputs * (weight > 0).astype(outputs.dtype)[:, None]

    def add_column(basis, k):
        v = q[:, k]
        for _ in range(2):
            v = v - basis @ (basis.T @ v)
        norm = jnp.sqrt(v @ v)
        keep = mask[k] & (norm > span_tolerance(q.dtype) * jnp.maximum(jnp.sqrt(q[:, k] @ q[:, k]), 1.0))
        column = jnp.where(keep, v / jnp.where(keep, norm, 1.0), 0.0)
        return basis.at[:, k].set(column), None

    basis, _ = jax.lax.scan(add_column, jnp.zeros_like(q), jnp.arange(q.shape[1]))
    return basis


def project_off(basis: jax.Array, v: jax.Array) -> jax.Array:
    """``v - B B^T v``, twice for stability. basis [n, K], v [n] or [n, A] -> the same shape."""
    for _ in range(2):
        v = v - basis @ (basis.T @ v)
    return v


@struct.dataclass
class SortedBatch:
    """Per-feature sort of a batch, reused by every step of a search.

    order [d, n] int32 sample indices by increasing value; sorted_x [d, n].
    """

    order: jax.Array
    sorted_x: jax.Array


def sort_batch(x: jax.Array) -> SortedBatch:
    order = jnp.argsort(x, axis=0).T.astype(jnp.int32)
    return SortedBatch(order, jnp.take_along_axis(x.T, order, axis=1))


def gradient_columns(g_perp: jax.Array) -> jax.Array:
    """The gradient as columns: g_perp [n] (one output) or [n, A] (A outputs) -> [n, M]."""
    return g_perp[:, None] if g_perp.ndim == 1 else g_perp


def _objective(g_sum, count, basis_sum, eps, parent_count=jnp.inf):
    """``||G_perp^T q|| / (||q_perp|| + eps)`` (``|g_perp . q|`` for one output) from the
    sufficient statistics of ``q``: the per-column sums ``G_perp^T q`` ([..., M]), the size ``|q|``
    and ``B^T q`` ([..., K]). -inf for empty candidates, for those
    with ``||q_perp|| <= eps`` (in the span of the current rules, duplicates included) and for
    refinements that keep the parent's extent (they cannot change the objective)."""
    proj_sq = jnp.sum(basis_sum**2, axis=-1)
    residual = count - proj_sq
    tol = span_tolerance(count.dtype) * jnp.maximum(jnp.maximum(count, proj_sq), 1.0)
    norm = jnp.sqrt(jnp.where(residual > tol, residual, 0.0))
    valid = (count > 0.5) & (count < parent_count - 0.5) & (norm > eps)
    fit = jnp.abs(g_sum[..., 0]) if g_sum.shape[-1] == 1 else jnp.sqrt(jnp.sum(g_sum**2, axis=-1))
    return jnp.where(valid, fit / (norm + eps), -jnp.inf)


def conjunction_score(extent, g_perp, basis, eps):
    """Objective of one conjunction given its 0/1 extent [n]; g_perp [n] or [n, A]."""
    return _objective(extent @ gradient_columns(g_perp), jnp.sum(extent), extent @ basis, eps)


@struct.dataclass
class OrderedStatistics:
    """A search's per-sample statistics in each feature's sorted order, gathered once per search
    (they do not change while a conjunction grows; only its extent does): g [d, n, M] the
    gradient columns, basis [d, n, K] the orthonormal basis."""

    g: jax.Array
    basis: jax.Array


def order_statistics(g_perp: jax.Array, basis: jax.Array, batch: SortedBatch) -> OrderedStatistics:
    """g_perp [n] or [n, A], basis [n, K] -> both gathered into every feature's sample order."""
    g = gradient_columns(g_perp)
    return OrderedStatistics(g[batch.order], basis[batch.order])


def refinement_scores(extent: jax.Array, ordered: OrderedStatistics, batch: SortedBatch,
                      props: Propositions, eps: float) -> jax.Array:
    """Objective of ``extent & (x_j <= t)`` and ``extent & (x_j >= t)`` for every candidate.

    extent [n] 0/1, ordered the search's g_perp [n] (or [n, A]: the multi-output objective) and
    basis [n, K] in sorted order (``order_statistics``) -> scores [d, T, 2] (last axis: <=, >=),
    by one prefix sweep per feature over the statistics ``[G_perp columns (M), 1, B (K)]``.
    """
    m = ordered.g.shape[-1]

    def per_feature(order, sorted_x, g, basis, thresholds, le_valid, ge_valid):
        e = extent[order][:, None]
        stats = jnp.concatenate([e * g, e, e * basis], 1)
        prefix = jnp.concatenate([jnp.zeros((1, stats.shape[1]), stats.dtype), jnp.cumsum(stats, 0)])
        total = prefix[-1]
        parent = total[m]
        le = prefix[jnp.searchsorted(sorted_x, thresholds, side="right")]  # [T, M+1+K]
        ge = total - prefix[jnp.searchsorted(sorted_x, thresholds, side="left")]
        s_le = jnp.where(le_valid, _objective(le[:, :m], le[:, m], le[:, m + 1:], eps, parent), -jnp.inf)
        s_ge = jnp.where(ge_valid, _objective(ge[:, :m], ge[:, m], ge[:, m + 1:], eps, parent), -jnp.inf)
        return jnp.stack([s_le, s_ge], axis=-1)

    return jax.vmap(per_feature)(
        batch.order, batch.sorted_x, ordered.g, ordered.basis, props.thresholds, props.le_valid, props.ge_valid
    )


def candidate_rank(batch: SortedBatch, props: Propositions, valid: jax.Array) -> jax.Array:
    """Tie-break priority of every candidate [d*T*2]: smaller support among the ``valid`` [n]
    samples first, then (feature, threshold, <= before >=) order, as in the reference code."""

    def supports(order, sorted_x, thresholds):
        counted = jnp.concatenate([jnp.zeros(1, jnp.int32), jnp.cumsum(valid[order].astype(jnp.int32))])
        le = counted[jnp.searchsorted(sorted_x, thresholds, side="right")]
        ge = counted[-1] - counted[jnp.searchsorted(sorted_x, thresholds, side="left")]
        return jnp.stack([le, ge], -1)

    support = jax.vmap(supports)(batch.order, batch.sorted_x, props.thresholds)
    order = jnp.argsort(support.reshape(-1), stable=True)
    return jnp.zeros_like(order).at[order].set(jnp.arange(order.shape[0], dtype=order.dtype))


def first_best(scores: jax.Array, rank: jax.Array) -> jax.Array:
    """Index of the maximum of ``scores`` [m], ties to the lowest ``rank`` [m]."""
    best = jnp.max(scores)
    return jnp.argmin(jnp.where(scores == best, rank, jnp.iinfo(rank.dtype).max))


def _decode(flat_index, props: Propositions):
    """Flat candidate index over [d, T, 2] -> (feature, threshold, sign)."""
    d, num_t = props.thresholds.shape
    feature, rest = jnp.divmod(flat_index, num_t * 2)
    t_index, direction = jnp.divmod(rest, 2)
    sign = jnp.where(direction == 0, 1.0, -1.0).astype(props.thresholds.dtype)
    return feature.astype(jnp.int32), props.thresholds[feature, t_index], sign


def _test(x, feature, threshold, sign):
    return (sign * x[:, feature] <= sign * threshold).astype(x.dtype)


@struct.dataclass
class SearchProblem:
    """One rule search, the single argument of every search strategy.

    x [n, d] samples, g_perp [n] the gradient with the current rules' span projected off (or
    [n, A], one column per output, for one rule shared by A outputs: the multi-output objective),
    basis [n, K] an orthonormal basis of that span (weighted), weight [n] sample weights (0: not
    in the batch), props the candidate propositions; ``eps`` the objective's
    ``|g_perp . q| / (||q_perp|| + eps)`` (a leaf, so it may be traced); static:
    ``max_conditions`` per rule and ``beam_width`` (searches that keep several candidates);
    ``sorted``: ``sort_batch(x)`` where the caller has it already (a fit's or an update's batch,
    sorted once for all its searches), else the search sorts ``x``.
    """

    x: jax.Array
    g_perp: jax.Array
    basis: jax.Array
    weight: jax.Array
    props: Propositions
    eps: jax.Array | float
    max_conditions: int = struct.field(pytree_node=False)
    beam_width: int = struct.field(pytree_node=False, default=1)
    sorted: SortedBatch | None = None

    def sorted_batch(self) -> SortedBatch:
        return sort_batch(self.x) if self.sorted is None else self.sorted


def greedy_search(problem: SearchProblem) -> Conjunction:
    """Greedy conjunction search from the empty rule.

    Adds the single best proposition while the objective strictly improves, up to
    ``max_conditions``; ties go to the first candidate in (feature, threshold, <= before >=) order.
    -> Conjunction with [C] fields.
    """
    x, g_perp, basis, weight, props = problem.x, problem.g_perp, problem.basis, problem.weight, problem.props
    max_conditions, eps = problem.max_conditions, problem.eps
    batch = problem.sorted_batch()
    ordered = order_statistics(g_perp, basis, batch)
    start = (weight > 0).astype(x.dtype)
    rank = candidate_rank(batch, props, weight > 0)

    def searching(carry):
        c, _, _, stopped = carry
        return (c < max_conditions) & ~stopped

    def step(carry):
        c, extent, conj, _ = carry
        scores = refinement_scores(extent, ordered, batch, props, eps).reshape(-1)
        best = first_best(scores, rank)
        improves = scores[best] > conj.score
        feature, threshold, sign = _decode(best, props)
        conj = Conjunction(
            features=conj.features.at[c].set(jnp.where(improves, feature, 0)),
            thresholds=conj.thresholds.at[c].set(jnp.where(improves, threshold, 0.0)),
            signs=conj.signs.at[c].set(jnp.where(improves, sign, 1.0)),
            cond_mask=conj.cond_mask.at[c].set(improves),
            score=jnp.where(improves, scores[best], conj.score),
        )
        extent = jnp.where(improves, extent * _test(x, feature, threshold, sign), extent)
        return c + 1, extent, conj, ~improves

    init = Conjunction(
        features=jnp.zeros(max_conditions, jnp.int32),
        thresholds=jnp.zeros(max_conditions, x.dtype),
        signs=jnp.ones(max_conditions, x.dtype),
        cond_mask=jnp.zeros(max_conditions, bool),
        score=conjunction_score(start, g_perp, basis, eps),
    )
    _, _, conj, _ = jax.lax.while_loop(searching, step, (jnp.zeros((), jnp.int32), start, init, jnp.array(False)))
    return conj


def beam_search(problem: SearchProblem) -> Conjunction:
    """Beam search over conjunctions: keep the ``beam_width`` best refinements at each depth and
    return the best conjunction seen at any depth (the empty rule included).

    Keeps ``problem.beam_width`` conjunctions per depth; returns a Conjunction with [C] fields.
    """
    x, g_perp, basis, weight, props = problem.x, problem.g_perp, problem.basis, problem.weight, problem.props
    eps, width, c_max = problem.eps, problem.beam_width, problem.max_conditions
    batch = problem.sorted_batch()
    ordered = order_statistics(g_perp, basis, batch)
    start = (weight > 0).astype(x.dtype)
    beam_extent = jnp.tile(start, (width, 1))
    empty = Conjunction(
        features=jnp.zeros((width, c_max), jnp.int32),
        thresholds=jnp.zeros((width, c_max), x.dtype),
        signs=jnp.ones((width, c_max), x.dtype),
        cond_mask=jnp.zeros((width, c_max), bool),
        score=jnp.full(width, -jnp.inf, x.dtype).at[0].set(conjunction_score(start, g_perp, basis, eps)),
    )
    alive = jnp.zeros(width, bool).at[0].set(True)
    best = jax.tree.map(lambda leaf: leaf[0], empty)

    def step(carry, c):
        extents, beam, alive, best = carry
        scores = jax.vmap(lambda e: refinement_scores(e, ordered, batch, props, eps))(extents)
        scores = jnp.where(alive[:, None, None, None], scores, -jnp.inf).reshape(-1)
        top_scores, top = jax.lax.top_k(scores, width)
        parent, candidate = jnp.divmod(top, scores.shape[0] // width)
        feature, threshold, sign = _decode(candidate, props)
        new_alive = jnp.isfinite(top_scores)
        beam = Conjunction(
            features=beam.features[parent].at[:, c].set(feature),
            thresholds=beam.thresholds[parent].at[:, c].set(threshold),
            signs=beam.signs[parent].at[:, c].set(sign),
            cond_mask=beam.cond_mask[parent].at[:, c].set(True),
            score=top_scores,
        )
        extents = extents[parent] * jax.vmap(lambda f, t, s: _test(x, f, t, s))(feature, threshold, sign)
        leader = jax.tree.map(lambda leaf: leaf[0], beam)
        better = new_alive[0] & (top_scores[0] > best.score)
        best = jax.tree.map(lambda new, old: jnp.where(better, new, old), leader, best)
        return (extents, beam, new_alive, best), None

    (_, _, _, best), _ = jax.lax.scan(step, (beam_extent, empty, alive, best), jnp.arange(c_max))
    return best


SEARCHES: dict[str, Callable[[SearchProblem], Conjunction]] = {"greedy": greedy_search, "beam": beam_search}
"""The rule searches by name (``NSACConfig.search``, ``fit_rule_ensemble(search=...)``): a new
search is one function ``SearchProblem -> Conjunction`` and one entry here."""
