"""OGB rule search against brute force: the refinement objective, basis, greedy and beam search,
and the candidate propositions. Float64 throughout (as the supervised learner runs)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from nsac_jax.core import ogb, propositions
from nsac_jax.util.compat import enable_x64

N, D, K, C = 40, 3, 4, 4
EPS = 1e-4
# relative gap below which two different extents count as (nearly) tied: the search's own tie
# tolerance (``ogb.tie_tolerance``), with a margin for its rounding
NEAR_TIE = 4 * ogb.tie_tolerance(np.float64)


_qcut = jax.jit(propositions.qcut_thresholds)
_quantiles = jax.jit(propositions.quantile_thresholds, static_argnums=1)


@pytest.fixture(autouse=True)
def _x64():
    with enable_x64(True):
        yield


# ---------------------------------------------------------------------------------------------
# Random problems: features with repeated values (threshold ties) and one few-valued feature,
# rule outputs with unused, duplicate and linearly dependent columns.


def make_problem(seed):
    rng = np.random.default_rng(seed)
    x = np.round(rng.standard_normal((N, D)), 1)
    x[:, D - 1] = rng.integers(0, 3, N)  # three distinct values: the "every distinct value" mode
    props = jax.device_get(_qcut(jnp.asarray(x)))
    outputs = np.zeros((N, K))
    for k in range(K):
        holds = np.ones(N, bool)
        for _ in range(rng.integers(1, 3)):
            j = rng.integers(D)
            t = np.quantile(x[:, j], rng.uniform(0.2, 0.8))
            holds &= x[:, j] <= t if rng.uniform() < 0.5 else x[:, j] >= t
        outputs[:, k] = holds
    kind = rng.integers(4)
    if kind == 1:
        outputs[:, 3] = outputs[:, 1]  # duplicate rule
    elif kind == 2:
        outputs[:, 2] = outputs[:, 0] * (1 - outputs[:, 1])
        outputs[:, 3] = outputs[:, 0] * outputs[:, 1]  # = column 0 - column 2: dependent
    mask = rng.uniform(size=K) < 0.75
    g = rng.standard_normal(N)
    if rng.uniform() < 0.5:  # gradient correlated with the features, as in boosting
        g = g + 2.0 * (x[:, 0] > 0) - 1.5 * (x[:, 1] < -0.5)
    return x, props, outputs, mask, g


def explicit_projector(outputs, mask):
    """v -> v minus its least-squares projection onto the used columns (no Gram-Schmidt)."""
    used = outputs[:, mask]
    if used.shape[1] == 0:
        return lambda v: v
    return lambda v: v - used @ np.linalg.lstsq(used, v, rcond=None)[0]


def candidates(x, props):
    """Every candidate in the flat [d, T, 2] order: (feature, threshold, sign, valid, test [n])."""
    out = []
    for j in range(D):
        for t_index in range(props.thresholds.shape[1]):
            t = props.thresholds[j, t_index]
            out.append((j, t, 1.0, bool(props.le_valid[j, t_index]), x[:, j] <= t))
            out.append((j, t, -1.0, bool(props.ge_valid[j, t_index]), x[:, j] >= t))
    return out


def brute_value(q, parent_count, g_perp, project):
    """The objective of one 0/1 extent by explicit projection; -inf where OGB rejects it."""
    c = q.sum()
    if c == 0 or c == parent_count:
        return -np.inf
    norm = np.linalg.norm(project(q))
    if norm**2 <= 1e-9 * max(c, 1.0) or norm <= EPS:
        return -np.inf
    return abs(g_perp @ q) / (norm + EPS)


def brute_rank(x, props):
    """Tie-break priority: support ascending, stable in the flat candidate order."""
    support = np.array([test.sum() for _, _, _, _, test in candidates(x, props)])
    order = np.argsort(support, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return rank


@functools.cache
def _jitted():
    def setup(x, outputs, mask, g):
        weight = jnp.ones(x.shape[0], x.dtype)
        basis = ogb.orthonormal_basis(outputs, mask, weight)
        return basis, ogb.project_off(basis, g)

    def scores(extent, g_perp, basis, x, props):
        return ogb.refinement_scores(extent, ogb.search_statistics(g_perp, basis), ogb.candidate_extents(x, props),
                                     props, EPS)

    def greedy(x, g_perp, basis, props):
        return ogb.greedy_search(ogb.SearchProblem(x, g_perp, basis, jnp.ones(x.shape[0], x.dtype), props, EPS, C))

    def beam(x, g_perp, basis, props, width):
        return ogb.beam_search(ogb.SearchProblem(x, g_perp, basis, jnp.ones(x.shape[0], x.dtype), props, EPS, C, width))

    return (jax.jit(setup), jax.jit(scores), jax.jit(greedy),
            jax.jit(beam, static_argnums=4), jax.jit(ogb.orthonormal_basis))


def conj_extent(conj, x):
    f, t, s, m = (np.asarray(a) for a in (conj.features, conj.thresholds, conj.signs, conj.cond_mask))
    holds = np.ones(x.shape[0], bool)
    for c in np.flatnonzero(m):
        holds &= s[c] * x[:, f[c]] <= s[c] * t[c]
    return holds.astype(float)


# ---------------------------------------------------------------------------------------------
# Refinement scores == brute force.


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), parent_kind=st.integers(0, 2))
def test_refinement_scores_equal_brute_force(seed, parent_kind):
    x, props, outputs, mask, g = make_problem(seed)
    setup, scores_fn, *_ = _jitted()
    basis, g_perp = setup(jnp.asarray(x), jnp.asarray(outputs), jnp.asarray(mask), jnp.asarray(g))
    project = explicit_projector(outputs, mask)
    g_perp_ref = project(g)
    np.testing.assert_allclose(np.asarray(g_perp), g_perp_ref, atol=1e-10)

    rng = np.random.default_rng(seed + 1)
    if parent_kind == 0:
        extent = np.ones(N)
    elif parent_kind == 1:
        extent = (x[:, 0] >= np.median(x[:, 0])).astype(float)
    else:
        extent = (rng.uniform(size=N) < 0.6).astype(float)

    got = np.asarray(scores_fn(jnp.asarray(extent), g_perp, basis, jnp.asarray(x), props)).reshape(-1)
    want = np.array([
        brute_value(extent * test, extent.sum(), g_perp_ref, project) if valid else -np.inf
        for _, _, _, valid, test in candidates(x, props)
    ])
    np.testing.assert_array_equal(np.isfinite(got), np.isfinite(want))
    finite = np.isfinite(want)
    np.testing.assert_allclose(got[finite], want[finite], rtol=1e-9, atol=1e-12)
    # conjunction_score of a single extent is the same formula
    want_root = brute_value(extent, np.inf, g_perp_ref, project)
    got_root = float(ogb.conjunction_score(jnp.asarray(extent), g_perp, basis, EPS))
    if np.isfinite(want_root):
        assert np.isclose(got_root, want_root, rtol=1e-9)
    else:
        assert got_root == -np.inf


def test_in_span_and_duplicate_candidates_are_rejected():
    """A candidate equal to a current rule, or in the span of the current rules, scores -inf."""
    x = np.tile(np.arange(10.0), (2, 1)).T  # x0 = x1 = 0..9, qcut thresholds at 1.8 .. 9
    props = _qcut(jnp.asarray(x))
    outputs = np.stack([x[:, 0] <= 3.6, x[:, 0] >= 5.4], 1).astype(float)  # two current rules
    g = np.random.default_rng(0).standard_normal(10)
    setup, scores_fn, *_ = _jitted()
    basis, g_perp = setup(jnp.asarray(x), jnp.asarray(outputs), jnp.ones(2, bool), jnp.asarray(g))
    s = np.asarray(scores_fn(jnp.ones(10), g_perp, basis, jnp.asarray(x), props))
    t = np.asarray(props.thresholds[0])
    for j in range(2):
        assert s[j, np.flatnonzero(np.isclose(t, 3.6))[0], 0] == -np.inf  # x <= 3.6 is rule 0
        assert s[j, np.flatnonzero(np.isclose(t, 5.4))[0], 1] == -np.inf  # x >= 5.4 is rule 1
        assert s[j, -1, 0] == -np.inf  # x <= max keeps the whole extent
    assert np.isfinite(s[0, 0, 0])  # x <= 1.8 is new


# ---------------------------------------------------------------------------------------------
# Orthonormal basis.


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), weighted=st.booleans())
def test_orthonormal_basis(seed, weighted):
    _, _, outputs, mask, _ = make_problem(seed)
    rng = np.random.default_rng(seed)
    if rng.uniform() < 0.3:
        outputs[:, rng.integers(K)] = 0.0  # an empty rule
    if weighted:  # zero weight drops a sample; positive weights of any size keep it
        weight = np.where(rng.uniform(size=N) < 0.25, 0.0, rng.uniform(0.01, 3.0, N))
    else:
        weight = np.ones(N)
    basis = np.asarray(_jitted()[4](jnp.asarray(outputs), jnp.asarray(mask), jnp.asarray(weight)))
    valid = weight > 0
    assert np.all(basis[~valid] == 0)
    assert np.all(basis[:, ~mask] == 0)
    kept = np.linalg.norm(basis, axis=0) > 0.5
    np.testing.assert_allclose(basis.T @ basis, np.diag(kept.astype(float)), atol=1e-12)
    # Gram-Schmidt in slot order: a column is kept exactly when it raises the rank.
    restricted = outputs * valid[:, None]
    rank = 0
    for k in range(K):
        if mask[k]:
            new_rank = np.linalg.matrix_rank(restricted[:, [j for j in range(k + 1) if mask[j]]])
            assert kept[k] == (new_rank > rank), k
            rank = new_rank
        else:
            assert not kept[k]
    # span(basis) == span(used columns on the valid samples)
    used = restricted[:, mask]
    if used.shape[1]:
        np.testing.assert_allclose(basis @ (basis.T @ used), used, atol=1e-10)
        assert kept.sum() == np.linalg.matrix_rank(used)


def test_orthonormal_basis_float32_keeps_small_new_rules():
    """With the RL's 1/n sample weights in float32, a rule adding a few new samples to the span
    is still a basis vector (its residual is far above float32 rounding)."""
    with enable_x64(False):
        n = 4096
        first = np.zeros(n, np.float32)
        first[:2000] = 1
        second = first.copy()
        second[2000:2010] = 1  # 10 samples outside the first rule
        outputs = jnp.asarray(np.stack([first, second], 1))
        basis = np.asarray(ogb.orthonormal_basis(outputs, jnp.ones(2, bool), jnp.full(n, 1.0 / n, jnp.float32)))
        assert np.linalg.norm(basis[:, 1]) > 0.99
        np.testing.assert_allclose(basis.T @ basis, np.eye(2), atol=1e-4)


def test_project_off():
    rng = np.random.default_rng(5)
    q, _ = np.linalg.qr(rng.standard_normal((30, 3)))
    basis = np.concatenate([q, np.zeros((30, 1))], 1)  # an unused (zero) column
    v = rng.standard_normal(30)
    got = np.asarray(ogb.project_off(jnp.asarray(basis), jnp.asarray(v)))
    np.testing.assert_allclose(got, v - q @ (q.T @ v), atol=1e-12)
    np.testing.assert_allclose(q.T @ got, 0.0, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# Greedy search == pure-Python greedy.


def brute_greedy(x, props, outputs, mask, g):
    """Spec section 13 of the reference: extend from the empty rule with the best proposition
    while the objective strictly improves. Returns (extent, score, depth) or None when two
    different extents (nearly) tie, where float rounding may decide either way."""
    project = explicit_projector(outputs, mask)
    g_perp = project(g)
    cands = candidates(x, props)
    rank = brute_rank(x, props)
    extent = np.ones(N)
    value = brute_value(extent, np.inf, g_perp, project)
    depth = 0
    for _ in range(C):
        values = np.array([
            brute_value(extent * test, extent.sum(), g_perp, project) if valid else -np.inf
            for _, _, _, valid, test in cands
        ])
        best_value = values.max()
        if not np.isfinite(best_value):
            break
        ties = np.flatnonzero(values >= best_value * (1 - NEAR_TIE))
        tied_extents = {tuple(extent * cands[i][4]) for i in ties}
        if len(tied_extents) > 1:
            return None
        if abs(best_value - value) <= NEAR_TIE * abs(best_value):
            return None
        if not best_value > value:
            break
        best = ties[np.argmin(rank[ties])]
        extent = extent * cands[best][4]
        value = best_value
        depth += 1
    return extent, value, depth


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_greedy_search_equals_brute_force(seed):
    x, props, outputs, mask, g = make_problem(seed)
    ref = brute_greedy(x, props, outputs, mask, g)
    assume(ref is not None)
    ref_extent, ref_value, ref_depth = ref
    setup, _, greedy, *_ = _jitted()
    basis, g_perp = setup(jnp.asarray(x), jnp.asarray(outputs), jnp.asarray(mask), jnp.asarray(g))
    conj = jax.device_get(greedy(jnp.asarray(x), g_perp, basis, props))
    np.testing.assert_array_equal(conj_extent(conj, x), ref_extent)
    assert int(np.sum(conj.cond_mask)) == ref_depth
    assert np.all(np.asarray(conj.cond_mask)[:ref_depth]) and not np.any(np.asarray(conj.cond_mask)[ref_depth:])
    if np.isfinite(ref_value):
        assert np.isclose(float(conj.score), ref_value, rtol=1e-9)
    else:
        assert float(conj.score) == -np.inf
    # the reported score is the objective of the returned conjunction
    assert np.isclose(float(ogb.conjunction_score(jnp.asarray(conj_extent(conj, x)), g_perp, basis, EPS)),
                      float(conj.score), rtol=1e-9) or ref_depth == 0


@functools.cache
def _own_and_given_candidates_search(width):
    search = ogb.greedy_search if width == 1 else ogb.beam_search

    def both(x, g_perp, basis, props):
        problem = ogb.SearchProblem(x, g_perp, basis, jnp.ones(x.shape[0], x.dtype), props, EPS, C, width)
        given = ogb.candidate_extents(x, props)
        blank = given.replace(matrix=jnp.zeros_like(given.matrix))  # every refinement empty
        return search(problem), search(problem.replace(candidates=given)), search(problem.replace(candidates=blank))

    return jax.jit(both)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), width=st.sampled_from([1, 3]))
def test_search_on_given_candidate_extents_is_the_same_search(seed, width):
    """A caller's ``candidate_extents(x, props)`` (built once per update) gives the very
    conjunction a search that builds them itself finds, and it is what the search reads: with
    every candidate's extent blanked no condition is added."""
    x, props, outputs, mask, g = make_problem(seed)
    setup, *_ = _jitted()
    basis, g_perp = setup(jnp.asarray(x), jnp.asarray(outputs), jnp.asarray(mask), jnp.asarray(g))
    own, given, blank = jax.device_get(_own_and_given_candidates_search(width)(jnp.asarray(x), g_perp, basis, props))
    for a, b in zip(jax.tree.leaves(own), jax.tree.leaves(given)):
        np.testing.assert_array_equal(a, b)
    assert not np.any(blank.cond_mask)  # differs from own wherever own has a condition


def test_greedy_tie_goes_to_smallest_support_then_first_candidate():
    """Two features with identical columns: every candidate on x1 ties with the same one on x0,
    so the rule must use x0 (first in the fixed order among equal support)."""
    rng = np.random.default_rng(3)
    col = rng.standard_normal(N)
    x = np.stack([col, col, rng.standard_normal(N)], 1)
    g = np.where(col > 0.5, 1.0, -0.3) + 0.1 * rng.standard_normal(N)
    props = _qcut(jnp.asarray(x))
    setup, _, greedy, *_ = _jitted()
    basis, g_perp = setup(jnp.asarray(x), jnp.zeros((N, K)), jnp.zeros(K, bool), jnp.asarray(g))
    conj = jax.device_get(greedy(jnp.asarray(x), g_perp, basis, props))
    used = np.asarray(conj.cond_mask)
    assert used.any()
    assert np.all(np.asarray(conj.features)[used] != 1)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_structural_tie_goes_to_the_smaller_support_whatever_the_rounding(dtype):
    """The current rule is ``-0.2 <= x0 < 0.5``, so ``x0 >= -0.2`` and ``x0 >= 0.5`` differ by a
    vector in its span: the same objective in exact arithmetic, and computed scores that differ by
    rounding alone (and by more than an ulp: the cancellation in ``|q| - ||B^T q||^2``). The
    search must take the smaller support, ``x0 >= 0.5``, and add no condition that only ties."""
    with enable_x64(dtype == np.float64):
        rng = np.random.default_rng(7)
        n = 400
        x = np.stack([np.linspace(-1, 1, n) + 1e-3, rng.standard_normal(n)], 1).astype(dtype)
        current = ((x[:, 0] >= -0.2) & (x[:, 0] < 0.5)).astype(dtype)[:, None]
        g = (np.where(x[:, 0] >= 0.5, 1.0, -0.4) + 0.05 * rng.standard_normal(n)).astype(dtype)
        thresholds = np.array([[-0.6, -0.2, 0.5], [-0.5, 0.0, 0.5]], dtype)
        props = propositions.Propositions(jnp.asarray(thresholds), jnp.ones((2, 3), bool), jnp.ones((2, 3), bool))
        weight = jnp.ones(n, dtype)
        basis = ogb.orthonormal_basis(jnp.asarray(current), jnp.ones(1, bool), weight)
        g_perp = ogb.project_off(basis, jnp.asarray(g))
        conj = jax.device_get(jax.jit(ogb.greedy_search)(
            ogb.SearchProblem(jnp.asarray(x), g_perp, basis, weight, props, EPS, 3)))
        scores = np.asarray(jax.jit(ogb.refinement_scores)(
            jnp.ones(n, dtype), ogb.search_statistics(g_perp, basis), ogb.candidate_extents(jnp.asarray(x), props),
            props, EPS))
    wide, narrow = scores[0, 1, 1], scores[0, 2, 1]  # x0 >= -0.2, x0 >= 0.5
    assert abs(wide - narrow) <= ogb.tie_tolerance(dtype) * abs(narrow)  # tied ...
    assert narrow >= scores.max() * (1 - ogb.tie_tolerance(dtype))  # ... at the top
    used = np.asarray(conj.cond_mask)
    assert used.sum() == 1 and conj.features[0] == 0 and conj.signs[0] == -1
    assert conj.thresholds[0] == dtype(0.5)


# ---------------------------------------------------------------------------------------------
# Beam search.


def brute_beam(x, props, outputs, mask, g, width):
    """Plain beam search over extents; returns the best score seen (the empty rule included),
    or None when a (near) tie between different extents decides what the beam keeps."""
    project = explicit_projector(outputs, mask)
    g_perp = project(g)
    cands = candidates(x, props)
    best = brute_value(np.ones(N), np.inf, g_perp, project)
    beam = [np.ones(N)]
    for _ in range(C):
        children = []
        for parent in beam:
            for _, _, _, valid, test in cands:
                v = brute_value(parent * test, parent.sum(), g_perp, project) if valid else -np.inf
                if np.isfinite(v):
                    children.append((v, parent * test))
        if not children:
            break
        children.sort(key=lambda item: -item[0])
        if len(children) > width:
            cut_value = children[width - 1][0]
            near = [e for v, e in children if abs(v - cut_value) <= NEAR_TIE * abs(cut_value)]
            if len({tuple(e) for e in near}) > 1:
                return None
        beam = [e for _, e in children[:width]]
        top = children[0][0]
        if abs(top - best) <= NEAR_TIE * abs(top):
            return None
        best = max(best, top)
    return best


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), width=st.sampled_from([1, 3]))
def test_beam_search(seed, width):
    x, props, outputs, mask, g = make_problem(seed)
    setup, _, greedy, beam, _ = _jitted()
    basis, g_perp = setup(jnp.asarray(x), jnp.asarray(outputs), jnp.asarray(mask), jnp.asarray(g))
    found = jax.device_get(beam(jnp.asarray(x), g_perp, basis, props, width))
    score = float(found.score)
    # the reported score is that of the returned conjunction
    extent = conj_extent(found, x)
    if np.asarray(found.cond_mask).any():
        assert np.isclose(float(ogb.conjunction_score(jnp.asarray(extent), g_perp, basis, EPS)), score, rtol=1e-9)
    # it keeps the best seen: at least the empty rule and the best single proposition
    project = explicit_projector(outputs, mask)
    singles = [brute_value(test.astype(float), N, project(g), project) if valid else -np.inf
               for _, _, _, valid, test in candidates(x, props)]
    empty = brute_value(np.ones(N), np.inf, project(g), project)
    assert score >= max(max(singles), empty) * (1 - 1e-9)
    # with width 1 the beam follows the greedy path past greedy's stopping point
    if width == 1 and brute_greedy(x, props, outputs, mask, g) is not None:
        greedy_score = float(greedy(jnp.asarray(x), g_perp, basis, props).score)
        assert score >= greedy_score * (1 - 1e-9)
    ref = brute_beam(x, props, outputs, mask, g, width)
    if ref is not None and np.isfinite(ref):
        assert np.isclose(score, ref, rtol=1e-9)


# ---------------------------------------------------------------------------------------------
# Candidate propositions.


def test_qcut_thresholds_continuous_equal_numpy_quantiles():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((101, 4)) * np.array([1.0, 10.0, 0.01, 3.0])
    p = jax.device_get(_qcut(jnp.asarray(x)))
    # bit for bit the edges pandas.qcut(x, 5) / fastogb use: np.quantile at np.linspace(0, 1, 6)[1:]
    np.testing.assert_array_equal(p.thresholds, np.quantile(x, np.linspace(0, 1, 6)[1:], axis=0).T)
    assert p.le_valid.all() and p.ge_valid.all()


@pytest.mark.parametrize("values", [[2.0], [0.0, 1.0], [-1.0, 0.5, 3.0], [1.0, 2.0, 3.0, 4.0, 5.0]])
def test_qcut_thresholds_few_distinct_values(values):
    rng = np.random.default_rng(len(values))
    x = np.stack([rng.choice(values, 50), rng.standard_normal(50)], 1)
    x[: len(values), 0] = values  # every value present
    p = jax.device_get(_qcut(jnp.asarray(x)))
    m = len(values)
    np.testing.assert_array_equal(p.thresholds[0, :m], sorted(values))
    # x <= v for all but the largest, x >= v for all but the smallest
    np.testing.assert_array_equal(p.le_valid[0], np.arange(5) < m - 1)
    np.testing.assert_array_equal(p.ge_valid[0], (np.arange(5) >= 1) & (np.arange(5) < m))


def test_qcut_thresholds_six_distinct_values_use_quantiles():
    x = np.repeat(np.arange(6.0), [1, 2, 3, 4, 5, 6])[:, None]
    p = jax.device_get(_qcut(jnp.asarray(x)))
    np.testing.assert_array_equal(p.thresholds[0], np.quantile(x[:, 0], np.linspace(0, 1, 6)[1:]))
    assert p.le_valid.all() and p.ge_valid.all()


def test_qcut_thresholds_ignore_zero_weight_samples():
    rng = np.random.default_rng(1)
    x = rng.standard_normal((60, 2))
    x[:, 1] = rng.integers(0, 4, 60)
    weight = (rng.uniform(size=60) < 0.7).astype(float)
    x[weight == 0, 1] = 99.0  # a value only dropped samples have
    got = jax.device_get(_qcut(jnp.asarray(x), jnp.asarray(weight)))
    want = jax.device_get(_qcut(jnp.asarray(x[weight > 0])))
    for name in ("thresholds", "le_valid", "ge_valid"):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name))


def test_qcut_candidates_equal_fastogb_propositions():
    encoding = pytest.importorskip("fastogb.encoding")
    rng = np.random.default_rng(2)
    x = np.stack([rng.standard_normal(200), rng.integers(0, 3, 200).astype(float), np.full(200, 1.5),
                  rng.integers(0, 6, 200).astype(float), rng.integers(0, 5, 200).astype(float)], 1)
    ref = {(p.column_index, p.constraint.op, float(p.constraint.value))
           for p in encoding.PropositionEncoder(max_col_attr=10).fit(x).propositions_}
    p = jax.device_get(_qcut(jnp.asarray(x)))
    ours = set()
    for j in range(x.shape[1]):
        for t in range(p.thresholds.shape[1]):
            if p.le_valid[j, t]:
                ours.add((j, "<=", float(p.thresholds[j, t])))
            if p.ge_valid[j, t]:
                ours.add((j, ">=", float(p.thresholds[j, t])))
    assert ours == ref


@pytest.mark.parametrize("num", [1, 4, 9])
def test_quantile_thresholds_equal_numpy(num):
    rng = np.random.default_rng(num)
    x = rng.standard_normal((77, 3))
    p = jax.device_get(_quantiles(jnp.asarray(x), num))
    levels = np.arange(1, num + 1) / (num + 1)
    np.testing.assert_array_equal(p.thresholds, np.quantile(x, levels, axis=0).T)
    assert p.thresholds.shape == (3, num) and p.le_valid.all() and p.ge_valid.all()
    weight = (rng.uniform(size=77) < 0.5).astype(float)
    pw = jax.device_get(_quantiles(jnp.asarray(x), num, jnp.asarray(weight)))
    np.testing.assert_array_equal(pw.thresholds, np.quantile(x[weight > 0], levels, axis=0).T)


def test_candidate_rank_orders_by_support_then_position():
    rng = np.random.default_rng(4)
    x = np.round(rng.standard_normal((N, D)), 1)
    props = jax.device_get(_qcut(jnp.asarray(x)))
    got = np.asarray(ogb.candidate_rank(ogb.candidate_extents(jnp.asarray(x), props), jnp.ones(N, bool)))
    np.testing.assert_array_equal(got, brute_rank(x, props))


def test_candidate_rank_counts_only_samples_with_weight():
    rng = np.random.default_rng(5)
    x = np.round(rng.standard_normal((N, D)), 1)
    valid = rng.uniform(size=N) < 0.6
    props = jax.device_get(_qcut(jnp.asarray(x)))
    got = np.asarray(ogb.candidate_rank(ogb.candidate_extents(jnp.asarray(x), props), jnp.asarray(valid)))
    np.testing.assert_array_equal(got, brute_rank(x[valid], props))


BINS = propositions.QCUT_BINS
QCUT_VALUES = [-np.inf, -1.0, -0.0, 0.0, 1.0, 2.0, 5.0, float(np.finfo(np.float32).max), np.inf, np.nan]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.sampled_from(QCUT_VALUES), min_size=12, max_size=12),
       st.lists(st.booleans(), min_size=12, max_size=12))
def test_qcut_distinct_values_are_numpys_unique(values, kept):
    """With few distinct values the thresholds are those of ``np.unique`` of the kept samples
    (the dropped ones counted as the dtype's largest value, as the code does), padded with it, in
    every slot, the invalid ones included; infinities and NaN are never values."""
    x = np.asarray(values, np.float32)[:, None]
    weight = np.asarray(kept, np.float32)
    big = np.finfo(np.float32).max
    distinct = np.unique(np.where(weight > 0, x[:, 0], big))[: BINS + 1]  # NaNs one value, -0.0 == 0.0
    distinct = np.concatenate([distinct, np.full(BINS + 1 - distinct.size, big, np.float32)])
    count = int(np.sum(distinct < big))
    got = jax.device_get(_qcut(jnp.asarray(x), jnp.asarray(weight)))
    if count <= BINS:
        np.testing.assert_array_equal(got.thresholds[0], distinct[:BINS])
        np.testing.assert_array_equal(got.le_valid[0], np.arange(BINS) < count - 1)
        np.testing.assert_array_equal(got.ge_valid[0], (np.arange(BINS) > 0) & (np.arange(BINS) < count))
    else:
        assert got.le_valid.all() and got.ge_valid.all()
