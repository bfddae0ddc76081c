"""Orthogonal Gradient Boosting rule search (Yang, Le Bodic, Kamp and Boley, AISTATS 2024).

For a gradient ``g [n]`` and the current rules' outputs, the best new rule maximises
``|g_perp . q| / (||q_perp|| + eps)``, ``_perp`` meaning projected off the span of the current
rules' outputs (held as an orthonormal basis ``B [n, K]``). For binary ``q``,
``||q_perp||^2 = |q| - ||B^T q||^2`` and ``g_perp . q = sum_{i in q} g_perp_i``: every candidate
refinement ``q = extent & (x_j <= t)`` (or ``>=``) is scored from the sums of ``[g_perp, 1, B]``
over its samples, and all of them at once are one matrix product with the candidates' 0/1
extents (``CandidateExtents``).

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
sums run over ``A`` gradient columns instead of one.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from nsac_jax.core.propositions import Propositions
from nsac_jax.util.sorting import sortable_keys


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
    The vectors are built as the rows of ``B^T`` [K, n], samples contiguous: reading and writing
    one column of a sample-major [n, K] array per step made this 3x slower (16 vmapped bases of
    n = 1,024, K = 12: 3.0 against 0.9 ms), the search's largest part.
    """
    q = (outputs * (weight > 0).astype(outputs.dtype)[:, None]).T  # [K, n]

    def add_row(basis, k):
        v = q[k]
        for _ in range(2):
            v = v - (basis @ v) @ basis
        norm = jnp.sqrt(v @ v)
        keep = mask[k] & (norm > span_tolerance(q.dtype) * jnp.maximum(jnp.sqrt(q[k] @ q[k]), 1.0))
        row = jnp.where(keep, v / jnp.where(keep, norm, 1.0), 0.0)
        return basis.at[k].set(row), None

    basis, _ = jax.lax.scan(add_row, jnp.zeros_like(q), jnp.arange(q.shape[0]))
    return basis.T


def project_off(basis: jax.Array, v: jax.Array) -> jax.Array:
    """``v - B B^T v``, twice for stability. basis [n, K], v [n] or [n, A] -> the same shape."""
    for _ in range(2):
        v = v - basis @ (basis.T @ v)
    return v


@struct.dataclass
class CandidateExtents:
    """Every candidate proposition's extent on a batch, fixed for all the searches of a fit or an
    update (the thresholds do not change while rules are searched; only a conjunction's extent
    does). matrix [d*T*2, n], 0/1 in x's dtype: row ``(j * T + t) * 2`` is ``x_j <= t_jt``,
    the next one ``x_j >= t_jt`` (the flat candidate index over [d, T, 2]). Candidates are rows
    and samples the contiguous axis, as for the statistics' rows: the product of two
    sample-contiguous operands was twice as fast as with samples as rows (32 vmapped fits of
    n = 2,000 in float64, 3.1 ms against 6.8 ms per product on this machine).

    Scoring every refinement of an extent is then one matrix product, ``matrix (extent * stats)^T``,
    where a search used to sort each feature, gather its statistics into that order and take prefix
    sums (XLA's CPU sort and cumulative sums are its dearest ops: the product is 2.3-5x faster on
    this machine, a search's cost is now that of a dense GEMM)."""

    matrix: jax.Array


def candidate_extents(x: jax.Array, props: Propositions) -> CandidateExtents:
    """x [n, d], props (thresholds [d, T]) -> the [d*T*2, n] extents of ``x_j <= t`` and ``x_j >= t``."""
    xt, t = x.T[:, None, :], props.thresholds[:, :, None].astype(x.dtype)  # [d, 1, n], [d, T, 1]
    both = jnp.stack([xt <= t, xt >= t], axis=2).astype(x.dtype)  # [d, T, 2, n]
    return CandidateExtents(both.reshape(-1, x.shape[0]))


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
class SearchStatistics:
    """A search's per-sample statistics, which do not change while a conjunction grows: rows
    [M+1+K, n] = ``[G_perp columns (M), 1, B (K)]`` transposed (samples contiguous, as in
    ``CandidateExtents``); num_gradients: M (static; M > 1 is the multi-output objective)."""

    rows: jax.Array
    num_gradients: int = struct.field(pytree_node=False)


def search_statistics(g_perp: jax.Array, basis: jax.Array) -> SearchStatistics:
    """g_perp [n] or [n, A], basis [n, K] -> the statistics [M+1+K, n] every refinement is scored from."""
    g = gradient_columns(g_perp)
    columns = jnp.concatenate([g, jnp.ones((g.shape[0], 1), g.dtype), basis.astype(g.dtype)], axis=1)
    return SearchStatistics(columns.T, g.shape[1])


def refinement_scores(extent: jax.Array, stats: SearchStatistics, candidates: CandidateExtents,
                      props: Propositions, eps: float) -> jax.Array:
    """Objective of ``extent & (x_j <= t)`` and ``extent & (x_j >= t)`` for every candidate.

    extent [n] 0/1, stats the search's ``search_statistics``, candidates the batch's
    ``candidate_extents`` -> scores [d, T, 2] (last axis: <=, >=), from the sums
    ``candidates (extent * stats)^T`` [d*T*2, M+1+K] (one matrix product).
    """
    m = stats.num_gradients
    # full precision: a GPU's default float32 matmul (TF32) would round the scores far past the tie tolerance
    sums = jnp.einsum("mn,cn->mc", candidates.matrix, extent[None, :] * stats.rows, precision=jax.lax.Precision.HIGHEST)
    parent = jnp.sum(extent)
    scores = _objective(sums[:, :m], sums[:, m], sums[:, m + 1:], eps, parent)
    valid = jnp.stack([props.le_valid, props.ge_valid], axis=-1).reshape(-1)
    return jnp.where(valid, scores, -jnp.inf).reshape(*props.thresholds.shape, 2)


def candidate_rank(candidates: CandidateExtents, valid: jax.Array) -> jax.Array:
    """Tie-break priority of every candidate [d*T*2]: smaller support among the ``valid`` [n]
    samples first, then (feature, threshold, <= before >=) order, as in the reference code."""
    support = jnp.matmul(candidates.matrix, valid.astype(candidates.matrix.dtype), precision=jax.lax.Precision.HIGHEST)
    order = jnp.argsort(sortable_keys(support), stable=True)  # integer keys: a faster sort, the same order
    return jnp.zeros_like(order).at[order].set(jnp.arange(order.shape[0], dtype=order.dtype))


def tie_tolerance(dtype) -> float:
    """Relative distance below which two candidates' scores count as tied (``first_best``):
    sqrt(eps), 1.5e-8 in float64, 3.5e-4 in float32."""
    return float(np.sqrt(np.finfo(dtype).eps))


def first_best(scores: jax.Array, rank: jax.Array) -> jax.Array:
    """Index of the maximum of ``scores`` [m], ties to the lowest ``rank`` [m]. Scores within a
    relative ``tie_tolerance`` of the maximum are ties: two candidates whose extents differ by a
    vector in the span of the current rules have the same objective in exact arithmetic, and
    their computed scores then differ by rounding alone, which the cancellation in
    ``|q| - ||B^T q||^2`` amplifies (79 ulps apart in one such tie of a 10,000-sample fit, where
    the next candidate was 10% lower). Without the tolerance the order of the sums would decide."""
    best = jnp.max(scores)
    tied = scores >= best - tie_tolerance(scores.dtype) * jnp.abs(best)
    return jnp.argmin(jnp.where(tied, rank, jnp.iinfo(rank.dtype).max))


def _decode(flat_index, props: Propositions):
    """Flat candidate index over [d, T, 2] -> (feature, threshold, sign)."""
    d, num_t = props.thresholds.shape
    feature, rest = jnp.divmod(flat_index, num_t * 2)
    t_index, direction = jnp.divmod(rest, 2)
    sign = jnp.where(direction == 0, 1.0, -1.0).astype(props.thresholds.dtype)
    return feature.astype(jnp.int32), props.thresholds[feature, t_index], sign


@struct.dataclass
class SearchProblem:
    """One rule search, the single argument of every search strategy.

    x [n, d] samples, g_perp [n] the gradient with the current rules' span projected off (or
    [n, A], one column per output, for one rule shared by A outputs: the multi-output objective),
    basis [n, K] an orthonormal basis of that span (weighted), weight [n] sample weights (0: not
    in the batch), props the candidate propositions; ``eps`` the objective's
    ``|g_perp . q| / (||q_perp|| + eps)`` (a leaf, so it may be traced); static:
    ``max_conditions`` per rule and ``beam_width`` (searches that keep several candidates);
    ``candidates``: ``candidate_extents(x, props)`` where the caller has it already (a fit's or an
    update's batch, built once for all its searches), else the search builds it.
    """

    x: jax.Array
    g_perp: jax.Array
    basis: jax.Array
    weight: jax.Array
    props: Propositions
    eps: jax.Array | float
    max_conditions: int = struct.field(pytree_node=False)
    beam_width: int = struct.field(pytree_node=False, default=1)
    candidates: CandidateExtents | None = None

    def candidate_extents(self) -> CandidateExtents:
        return candidate_extents(self.x, self.props) if self.candidates is None else self.candidates


def greedy_search(problem: SearchProblem) -> Conjunction:
    """Greedy conjunction search from the empty rule.

    Adds the single best proposition while the objective improves by more than a tie
    (``tie_tolerance``), up to ``max_conditions``; ties go to the smallest support, then to the
    first candidate in (feature, threshold, <= before >=) order (``candidate_rank``).
    -> Conjunction with [C] fields.
    """
    x, g_perp, basis, weight, props = problem.x, problem.g_perp, problem.basis, problem.weight, problem.props
    max_conditions, eps = problem.max_conditions, problem.eps
    candidates = problem.candidate_extents()
    stats = search_statistics(g_perp, basis)
    start = (weight > 0).astype(x.dtype)
    rank = candidate_rank(candidates, weight > 0)

    def searching(carry):
        c, _, _, stopped = carry
        return (c < max_conditions) & ~stopped

    def step(carry):
        c, extent, conj, _ = carry
        scores = refinement_scores(extent, stats, candidates, props, eps).reshape(-1)
        best = first_best(scores, rank)
        # a refinement must beat the parent by more than a tie (``first_best``): in the same
        # objective it only adds a condition
        bar = conj.score + tie_tolerance(scores.dtype) * jnp.abs(conj.score)
        improves = jnp.max(scores) > jnp.where(jnp.isfinite(conj.score), bar, conj.score)  # best taken: a tie of the max
        feature, threshold, sign = _decode(best, props)
        conj = Conjunction(
            features=conj.features.at[c].set(jnp.where(improves, feature, 0)),
            thresholds=conj.thresholds.at[c].set(jnp.where(improves, threshold, 0.0)),
            signs=conj.signs.at[c].set(jnp.where(improves, sign, 1.0)),
            cond_mask=conj.cond_mask.at[c].set(improves),
            score=jnp.where(improves, scores[best], conj.score),
        )
        extent = jnp.where(improves, extent * candidates.matrix[best], extent)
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
    candidates = problem.candidate_extents()
    stats = search_statistics(g_perp, basis)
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
        scores = jax.vmap(lambda e: refinement_scores(e, stats, candidates, props, eps))(extents)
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
        extents = extents[parent] * candidates.matrix[candidate]
        leader = jax.tree.map(lambda leaf: leaf[0], beam)
        better = new_alive[0] & (top_scores[0] > best.score)
        best = jax.tree.map(lambda new, old: jnp.where(better, new, old), leader, best)
        return (extents, beam, new_alive, best), None

    (_, _, _, best), _ = jax.lax.scan(step, (beam_extent, empty, alive, best), jnp.arange(c_max))
    return best


SEARCHES: dict[str, Callable[[SearchProblem], Conjunction]] = {"greedy": greedy_search, "beam": beam_search}
"""The rule searches by name (``NSACConfig.search``, ``fit_rule_ensemble(search=...)``): a new
search is one function ``SearchProblem -> Conjunction`` and one entry here."""
