"""Damped Newton refit against scipy.optimize, degenerate inputs, monotone loss, and the
boosting step's rule replacement."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
from hypothesis import given, settings
from hypothesis import strategies as st
from jaxpr_primitives import primitive_counts

from nsac_jax.core import boosting, propositions, refit
from nsac_jax.core.rules import empty_ensemble, masked_logits
from nsac_jax.learning.nsac import policy_gradient_loss
from nsac_jax.util.compat import enable_x64

PG_LOSS = policy_gradient_loss(kl_coef=0.5, entropy_coef=0.01)
LOSSES = {"squared": refit.squared_loss, "logistic": refit.logistic_loss, "pg": PG_LOSS}
N, K = 120, 6


@pytest.fixture(autouse=True)
def _x64():
    with enable_x64(True):
        yield


def rule_outputs(rng, n, a, k):
    """Random 0/1 rule outputs [n, a, k] from threshold conjunctions on random features."""
    x = rng.standard_normal((n, 3))
    out = np.ones((n, a, k))
    for i in range(a):
        for j in range(k):
            for _ in range(rng.integers(1, 3)):
                f = rng.integers(3)
                t = rng.uniform(-1, 1)
                out[:, i, j] *= (x[:, f] <= t) if rng.uniform() < 0.5 else (x[:, f] >= t)
    return out


def make_problem(kind, seed, n=N):
    """(outputs [n, A, K], targets, sample_weight [n]) for one of the three losses."""
    rng = np.random.default_rng(seed)
    if kind == "pg":
        a = 3
        outputs = rule_outputs(rng, n, a, K)
        logits = rng.standard_normal((n, a))
        old_logp = logits - np.log(np.exp(logits).sum(1, keepdims=True))
        targets = (jnp.asarray(rng.integers(0, a, n), jnp.int32), jnp.asarray(rng.standard_normal(n)),
                   jnp.asarray(old_logp), jnp.ones((n, a), bool))  # every action legal
        weight = np.full(n, 1.0 / n)
    else:
        outputs = rule_outputs(rng, n, 1, K)
        signal = outputs[:, 0] @ rng.standard_normal(K)
        if kind == "squared":
            targets = jnp.asarray(signal + 0.5 * rng.standard_normal(n))
        else:
            targets = jnp.asarray(np.where(rng.uniform(size=n) < 1 / (1 + np.exp(-signal)), 1.0, -1.0))
        weight = np.ones(n)
    return jnp.asarray(outputs), targets, jnp.asarray(weight)


def to_float32(tree):
    """``tree`` with its float64 leaves cast to float32 (the precision training runs in)."""
    return jax.tree.map(lambda leaf: leaf.astype(jnp.float32) if leaf.dtype == jnp.float64 else leaf, tree)


@functools.cache
def jitted_refit(kind, num_steps):
    return jax.jit(lambda w, m, o, t, sw, reg: refit.newton_refit(w, m, o, LOSSES[kind], t, sw, reg, num_steps))


@functools.cache
def jitted_loss(kind):
    return jax.jit(lambda w, m, o, t, sw, reg: refit.total_loss(w, m, o, LOSSES[kind], t, sw, reg))


@functools.cache
def _scipy_objective(kind):
    """The same loss on a flat weight vector; unused weights are pinned at 0 by an extra penalty."""

    def f(v, mask, outputs, targets, weight, reg):
        w = v.reshape(mask.shape)
        pin = 0.5 * jnp.sum(jnp.where(mask, 0.0, w) ** 2)
        return refit.total_loss(w, mask, outputs, LOSSES[kind], targets, weight, reg) + pin

    return jax.jit(f), jax.jit(jax.grad(f)), jax.jit(jax.hessian(f))


def scipy_optimum(kind, mask, outputs, targets, weight, reg):
    """Minimise the same loss with scipy (trust-exact on jax derivatives)."""
    f, grad, hess = _scipy_objective(kind)
    args = (mask, outputs, targets, weight, reg)
    res = scipy.optimize.minimize(
        lambda v: float(f(v, *args)), np.zeros(mask.size), jac=lambda v: np.asarray(grad(v, *args)),
        hess=lambda v: np.asarray(hess(v, *args)), method="trust-exact", options={"gtol": 1e-11, "maxiter": 500},
    )
    # trust-exact may stop at the rounding floor with "bad approximation": check optimality directly
    assert np.max(np.abs(np.asarray(grad(res.x, *args)))) < 1e-7 * (1 + abs(res.fun)), res
    return res.x.reshape(mask.shape), float(res.fun)


@pytest.mark.parametrize("kind,reg", [("squared", 1.0), ("squared", 0.01), ("logistic", 1.0),
                                      ("logistic", 0.1), ("pg", 0.01), ("pg", 0.001)])
@pytest.mark.parametrize("seed", [0, 1])
def test_newton_reaches_scipy_optimum(kind, reg, seed):
    outputs, targets, weight = make_problem(kind, seed)
    a = outputs.shape[1]
    mask = jnp.asarray(np.random.default_rng(seed + 10).uniform(size=(a, K)) < 0.8).at[0, 0].set(True)
    start = jnp.asarray(np.random.default_rng(seed + 20).standard_normal((a, K)))
    want_w, want_loss = scipy_optimum(kind, mask, outputs, targets, weight, reg)
    got_w = np.asarray(jitted_refit(kind, 25)(start, mask, outputs, targets, weight, reg))
    got_loss = float(jitted_loss(kind)(jnp.asarray(got_w), mask, outputs, targets, weight, reg))
    assert np.all(got_w[~np.asarray(mask)] == 0)  # unused rules keep weight 0
    assert got_loss <= want_loss + 1e-10 * abs(want_loss)
    assert abs(got_loss - want_loss) <= 1e-9 * abs(want_loss)
    np.testing.assert_allclose(got_w, want_w, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("kind,reg", [("squared", 0.01), ("logistic", 0.1), ("pg", 0.001)])
def test_float32_refit_stops_only_at_the_optimum(kind, reg):
    """The Newton-decrement stop (below 8 float32 ulps of the loss) ends a float32 refit only where
    the float64 optimum's loss is reached to float32 precision, from a start far from it."""
    outputs, targets, weight = make_problem(kind, 0)
    a = outputs.shape[1]
    mask = jnp.asarray(np.random.default_rng(10).uniform(size=(a, K)) < 0.8).at[0, 0].set(True)
    _, want_loss = scipy_optimum(kind, mask, outputs, targets, weight, reg)
    start = jnp.asarray(np.random.default_rng(20).standard_normal((a, K)), jnp.float32)
    got_w = jitted_refit(kind, 25)(start, mask, *to_float32((outputs, targets, weight)), reg)
    assert got_w.dtype == jnp.float32
    got_loss = float(jitted_loss(kind)(jnp.asarray(got_w, jnp.float64), mask, outputs, targets, weight, reg))
    assert abs(got_loss - want_loss) <= 1e-5 * abs(want_loss)


@functools.cache
def _nonconvex_pg(entropy_coef):
    """The actor loss with ``entropy_coef``: its refit, loss, gradient [A, K] and Hessian [A, K, A, K], jitted."""
    loss = policy_gradient_loss(kl_coef=0.5, entropy_coef=entropy_coef)

    def total(w, m, o, t, sw):
        return refit.total_loss(w, m, o, loss, t, sw, 0.001)

    return (jax.jit(lambda w, m, o, t, sw: refit.newton_refit(w, m, o, loss, t, sw, 0.001, 25)),
            jax.jit(total), jax.jit(jax.grad(total)), jax.jit(jax.hessian(total)))


NONCONVEX_STARTS = {(0, 0.0), (0, 0.1), (1, 0.1), (0, 0.5), (1, 0.5), (2, 0.5)}  # (seed, entropy_coef)


@pytest.mark.parametrize("entropy_coef", [0.0, 0.1, 0.5])
@pytest.mark.parametrize("seed", range(4))
def test_refit_of_a_nonconvex_actor_loss_ends_at_a_local_minimum(entropy_coef, seed):
    """With negative advantages and an entropy bonus the actor's loss is not convex: at 6 of these
    12 random starts (``NONCONVEX_STARTS``, checked) its Hessian has a negative eigenvalue. The
    refit still ends, on each of them, where the gradient is 0 and the Hessian positive definite: a
    local minimum (saddle-free Newton can still stop at a saddle point in general).
    (Clipping negative curvature up to the floor instead stopped 6 of the 12 refits where the
    gradient was up to 0.23.)"""
    outputs, targets, weight = make_problem("pg", seed)
    a = outputs.shape[1]
    mask = jnp.ones((a, K), bool)
    start = jnp.asarray(np.random.default_rng(seed + 20).standard_normal((a, K)))
    fit, loss, grad, hess = _nonconvex_pg(entropy_coef)
    args = (mask, outputs, targets, weight)
    got = fit(start, *args)
    eig_start = np.linalg.eigvalsh(np.asarray(hess(start, *args)).reshape(a * K, a * K))
    eig_end = np.linalg.eigvalsh(np.asarray(hess(got, *args)).reshape(a * K, a * K))
    assert (eig_start[0] < 0) == ((seed, entropy_coef) in NONCONVEX_STARTS)  # not convex where it starts
    assert float(loss(got, *args)) < float(loss(start, *args))
    assert np.max(np.abs(np.asarray(grad(got, *args)))) < 1e-8
    assert eig_end[0] > 0
    # in float32, as training runs it, the refit reaches the same minimum's loss
    got32 = fit(*to_float32((start, mask, outputs, targets, weight)))
    assert got32.dtype == jnp.float32
    got32_loss, want = float(loss(jnp.asarray(got32, jnp.float64), *args)), float(loss(got, *args))
    assert abs(got32_loss - want) <= 1e-5 * (1 + abs(want))


def test_squared_loss_is_solved_in_one_step():
    outputs, targets, weight = make_problem("squared", 3)
    mask = jnp.ones((1, K), bool)
    w1 = np.asarray(jitted_refit("squared", 1)(jnp.zeros((1, K)), mask, outputs, targets, weight, 1.0))
    a = np.asarray(outputs)[:, 0]
    exact = np.linalg.solve(a.T @ a + 0.5 * np.eye(K), a.T @ np.asarray(targets))  # (A'A + reg/2) w = A'y
    np.testing.assert_allclose(w1[0], exact, rtol=1e-9, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# Closed-form score derivatives (what the refit uses) equal autodiff's.


def _autodiff_and_closed_form(loss, scores, targets):
    auto = jax.vmap(lambda f, t: (jax.grad(loss)(f, t), jax.hessian(loss)(f, t)))(scores, targets)
    return auto, jax.vmap(refit.score_derivatives(loss))(scores, targets)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), scale=st.sampled_from([0.1, 1.0, 8.0]))
def test_squared_and_logistic_derivatives_equal_autodiff(seed, scale):
    rng = np.random.default_rng(seed)
    scores = jnp.asarray(scale * rng.standard_normal((50, 1)))
    for loss, y in ((refit.squared_loss, rng.standard_normal(50)), (refit.logistic_loss, rng.choice([-1.0, 1.0], 50))):
        (g, h), (cg, ch) = _autodiff_and_closed_form(loss, scores, jnp.asarray(y))
        np.testing.assert_allclose(np.asarray(cg), np.asarray(g), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(np.asarray(ch), np.asarray(h), rtol=1e-12, atol=1e-14)


@jax.jit
def _pg_derivatives(scores, targets, kl_coef, entropy_coef):
    return _autodiff_and_closed_form(policy_gradient_loss(kl_coef, entropy_coef), scores, targets)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), num_actions=st.integers(1, 6), kl_coef=st.sampled_from([0.0, 0.5, 5.0]),
       entropy_coef=st.sampled_from([0.0, 0.01, 0.3]), masked=st.booleans())
def test_policy_gradient_derivatives_equal_autodiff(seed, num_actions, kl_coef, entropy_coef, masked):
    """Random scores, advantages, behaviour policies and masks (some rows with one legal action):
    the actor loss's closed-form gradient and Hessian are autodiff's, and zero on illegal actions."""
    rng = np.random.default_rng(seed)
    n = 40
    mask = rng.uniform(size=(n, num_actions)) < (0.6 if masked else 1.1)
    mask[np.arange(n), rng.integers(0, num_actions, n)] = True  # at least one legal action
    if masked:
        mask[:4] = np.arange(num_actions) == rng.integers(num_actions)
    mask = jnp.asarray(mask)
    scores = jnp.asarray(3.0 * rng.standard_normal((n, num_actions)))
    old = jax.nn.log_softmax(masked_logits(jnp.asarray(rng.standard_normal((n, num_actions))), mask))
    actions = jax.random.categorical(jax.random.key(seed % 1000), old).astype(jnp.int32)
    targets = (actions, jnp.asarray(rng.standard_normal(n)), old, mask)
    (g, h), (cg, ch) = _pg_derivatives(scores, targets, kl_coef, entropy_coef)
    np.testing.assert_allclose(np.asarray(cg), np.asarray(g), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.asarray(ch), np.asarray(h), rtol=1e-9, atol=1e-12)
    illegal = ~np.asarray(mask)
    assert np.all(np.asarray(cg)[illegal] == 0.0)
    assert np.all(np.asarray(ch)[illegal[:, :, None] | illegal[:, None, :]] == 0.0)


# ---------------------------------------------------------------------------------------------
# Degenerate inputs: never NaN or inf, and still the optimum where one exists.


def _check_finite_and_not_worse(kind, w0, mask, outputs, targets, weight, reg, steps=25):
    w = np.asarray(jitted_refit(kind, steps)(jnp.asarray(w0), jnp.asarray(mask), jnp.asarray(outputs),
                                             targets, jnp.asarray(weight), reg))
    assert np.all(np.isfinite(w)), w
    loss = jitted_loss(kind)
    before = float(loss(jnp.asarray(w0), jnp.asarray(mask), jnp.asarray(outputs), targets, jnp.asarray(weight), reg))
    after = float(loss(jnp.asarray(w), jnp.asarray(mask), jnp.asarray(outputs), targets, jnp.asarray(weight), reg))
    assert np.isfinite(after) and after <= before * (1 + 1e-12) + 1e-300
    return w, after


def test_all_zero_gradient_stays_put():
    outputs, _, weight = make_problem("squared", 4)
    w, _ = _check_finite_and_not_worse("squared", np.zeros((1, K)), np.ones((1, K), bool), outputs,
                                       jnp.zeros(N), weight, 1.0)
    np.testing.assert_array_equal(w, 0.0)
    w, _ = _check_finite_and_not_worse("squared", np.zeros((1, K)), np.ones((1, K), bool), outputs,
                                       jnp.zeros(N), weight, 0.0)
    np.testing.assert_array_equal(w, 0.0)


@pytest.mark.parametrize("reg", [0.0, 1.0])
def test_duplicate_rules(reg):
    outputs, targets, weight = make_problem("squared", 5)
    outputs = np.asarray(outputs).copy()
    outputs[:, 0, 1] = outputs[:, 0, 0]
    outputs[:, 0, 2] = outputs[:, 0, 0]  # three identical rules: singular without the penalty
    w, loss = _check_finite_and_not_worse("squared", np.zeros((1, K)), np.ones((1, K), bool), outputs,
                                          targets, weight, reg)
    a = outputs[:, 0]
    y = np.asarray(targets)
    if reg == 0.0:  # any least-squares solution is optimal
        best = np.sum((y - a @ np.linalg.lstsq(a, y, rcond=None)[0]) ** 2)
        assert loss <= best * (1 + 1e-8)
    else:  # with the penalty the duplicates share the weight equally
        np.testing.assert_allclose(w[0, :3], w[0, 0], rtol=1e-9)
    for kind in ("logistic",):
        _, ylog, _ = make_problem(kind, 5)
        _check_finite_and_not_worse(kind, np.zeros((1, K)), np.ones((1, K), bool), outputs, ylog, weight, reg)


@pytest.mark.parametrize("kind", ["squared", "logistic", "pg"])
@pytest.mark.parametrize("reg", [0.0, 1.0])
def test_one_sample(kind, reg):
    outputs, targets, weight = make_problem(kind, 6, n=1)
    a = outputs.shape[1]
    outputs = jnp.ones_like(outputs)
    w, loss = _check_finite_and_not_worse(kind, np.zeros((a, K)), np.ones((a, K), bool), outputs, targets, weight, reg)
    if kind == "squared":  # (y - K w)^2 + reg/2 ||w||^2 is minimised by w = y / (K + reg/2)
        np.testing.assert_allclose(w, float(targets[0]) / (K + reg / 2), rtol=1e-9)


@pytest.mark.parametrize("kind", ["squared", "logistic", "pg"])
@pytest.mark.parametrize("reg", [0.0, 0.1])
def test_constant_and_empty_rules(kind, reg):
    """Rules that always hold (constant features) or never hold (empty extent), and unused slots."""
    outputs, targets, weight = make_problem(kind, 7)
    outputs = np.asarray(outputs).copy()
    outputs[:, :, 0] = 1.0  # holds everywhere
    outputs[:, :, 1] = 0.0  # holds nowhere: a zero row and column in the Hessian
    outputs[:, :, 2] = 1.0  # a second always-true rule: duplicate of rule 0
    a = outputs.shape[1]
    mask = np.ones((a, K), bool)
    w, _ = _check_finite_and_not_worse(kind, np.zeros((a, K)), mask, outputs, targets, weight, reg)
    if reg > 0:  # the empty rule gets no gradient and no weight (any weight is optimal at reg 0)
        np.testing.assert_allclose(w[:, 1], 0.0, atol=1e-9)
    _check_finite_and_not_worse(kind, np.zeros((a, K)), np.zeros((a, K), bool), outputs, targets, weight, reg)
    # every rule empty
    w, _ = _check_finite_and_not_worse(kind, np.zeros((a, K)), mask, np.zeros_like(outputs), targets, weight, reg)
    np.testing.assert_array_equal(w, 0.0)


def test_separable_logistic_without_penalty_stays_finite():
    rng = np.random.default_rng(8)
    outputs = (rng.uniform(size=(N, 1, K)) < 0.5).astype(float)
    y = np.where(outputs[:, 0, 0] > 0, 1.0, -1.0)  # rule 0 separates the labels perfectly
    _check_finite_and_not_worse("logistic", np.zeros((1, K)), np.ones((1, K), bool), outputs, jnp.asarray(y),
                                np.ones(N), 0.0)
    # a huge starting point: saturated sigmoid, vanishing curvature
    _check_finite_and_not_worse("logistic", np.full((1, K), 500.0), np.ones((1, K), bool), outputs,
                                jnp.asarray(y), np.ones(N), 0.0)
    _check_finite_and_not_worse("logistic", np.full((1, K), -500.0), np.ones((1, K), bool), outputs,
                                jnp.asarray(y), np.ones(N), 1e-3)


# ---------------------------------------------------------------------------------------------
# The loss never increases, step by step.


@settings(max_examples=25, deadline=None)
@given(kind=st.sampled_from(["squared", "logistic", "pg"]), seed=st.integers(0, 2**31 - 1),
       reg=st.sampled_from([0.0, 0.01, 1.0]), scale=st.sampled_from([0.0, 1.0, 30.0]))
def test_loss_never_increases(kind, seed, reg, scale):
    outputs, targets, weight = make_problem(kind, seed)
    rng = np.random.default_rng(seed)
    a = outputs.shape[1]
    mask = jnp.asarray(rng.uniform(size=(a, K)) < 0.8)
    w = jnp.asarray(scale * rng.standard_normal((a, K)))
    step, loss = jitted_refit(kind, 1), jitted_loss(kind)
    previous = float(loss(w, mask, outputs, targets, weight, reg))
    for _ in range(6):
        w = step(w, mask, outputs, targets, weight, reg)
        current = float(loss(w, mask, outputs, targets, weight, reg))
        assert np.all(np.isfinite(np.asarray(w)))
        assert current <= previous + 1e-12 * abs(previous), (previous, current)
        previous = current


# ---------------------------------------------------------------------------------------------
# Boosting step: adding and replacing rules never increases the regularised loss.


@functools.cache
def jitted_boost(kind, replacement):
    cfg = boosting.SearchConfig(search="greedy", reg=0.01 if kind == "pg" else 1.0, newton_steps=4,
                                replacement=replacement)
    step = jax.jit(lambda e, b: boosting.boost_step(e, b, LOSSES[kind], cfg))
    loss = jax.jit(lambda e, b: boosting.ensemble_loss(e, b, LOSSES[kind], cfg.reg))
    return step, loss


_quantiles = jax.jit(propositions.quantile_thresholds, static_argnums=1)


def boost_batch(kind, seed, n=200, d=3):
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((n, d))
    f = np.sin(2 * x[:, 0]) + (x[:, 1] > 0.3) - 0.5 * x[:, 2] ** 2
    if kind == "squared":
        targets = jnp.asarray(f + 0.3 * rng.standard_normal(n))
        weight = jnp.ones(n)
    elif kind == "logistic":
        targets = jnp.asarray(np.where(rng.uniform(size=n) < 1 / (1 + np.exp(-2 * f)), 1.0, -1.0))
        weight = jnp.ones(n)
    else:
        logits = rng.standard_normal((n, 2))
        old = logits - np.log(np.exp(logits).sum(1, keepdims=True))
        targets = (jnp.asarray(rng.integers(0, 2, n), jnp.int32), jnp.asarray(f - f.mean()), jnp.asarray(old),
                   jnp.ones((n, 2), bool))  # every action legal
        weight = jnp.full(n, 1.0 / n)
    xj = jnp.asarray(x)
    return boosting.Batch(xj, targets, weight, _quantiles(xj, 6, weight))


def float64_ensemble(a, k, c):
    e = empty_ensemble(a, k, c)
    return e.replace(thresholds=e.thresholds.astype(jnp.float64), weights=e.weights.astype(jnp.float64))


@pytest.mark.parametrize("kind", ["squared", "pg"])  # logistic: covered by the fastogb parity tests
def test_boost_step_adding_then_replacing_never_increases_loss(kind):
    a = 2 if kind == "pg" else 1
    k = 3
    step, loss = jitted_boost(kind, True)
    ensemble = float64_ensemble(a, k, 2)
    accepted_replacements = rejected_replacements = 0
    for i in range(k + 6):
        batch = boost_batch(kind, seed=i if i >= k else 0)  # a new batch for every replacement
        before = float(loss(ensemble, batch))
        new, info = step(ensemble, batch)
        after = float(loss(new, batch))
        assert np.isfinite(after) and after <= before + 1e-12 * abs(before), (i, before, after)
        assert np.isclose(float(info.loss), after, rtol=1e-12)
        full = bool(np.asarray(info.full).all())
        assert full == (i >= k)
        if full:
            accepted_replacements += bool(info.accepted)
            rejected_replacements += not bool(info.accepted)
            # the result stays full and within its slots
            assert np.asarray(new.rule_mask).all()
        else:
            assert bool(info.accepted)
            assert int(np.asarray(new.rule_mask).sum()) == a * (i + 1)
        assert np.all(np.isfinite(np.asarray(new.weights)))
        ensemble = new
    assert accepted_replacements + rejected_replacements == 6


@pytest.mark.parametrize("kind", ["squared", "pg"])
def test_replacement_on_random_full_ensembles_never_increases_loss(kind):
    """Any full ensemble (random rules, random weights): the result's loss <= the input's, and a
    rejected replacement returns the input's rules (refit)."""
    a = 2 if kind == "pg" else 1
    k, c = 3, 2
    step, loss = jitted_boost(kind, True)
    outcomes = set()
    for seed in range(4):
        rng = np.random.default_rng(seed)
        batch = boost_batch(kind, seed)
        ensemble = float64_ensemble(a, k, c).replace(
            features=jnp.asarray(rng.integers(0, 3, (a, k, c)), jnp.int32),
            thresholds=jnp.asarray(rng.uniform(-1, 1, (a, k, c))),
            signs=jnp.asarray(rng.choice([-1.0, 1.0], (a, k, c)), jnp.float32),
            cond_mask=jnp.asarray(rng.uniform(size=(a, k, c)) < 0.7),
            weights=jnp.asarray(rng.standard_normal((a, k)) * [0.01, 1.0, 5.0, 0.1][seed]),
            rule_mask=jnp.ones((a, k), bool),
        )
        before = float(loss(ensemble, batch))
        new, info = step(ensemble, batch)
        after = float(loss(new, batch))
        assert after <= before + 1e-12 * abs(before)
        assert np.asarray(info.full).all()
        outcomes.add(bool(info.accepted))
        if not bool(info.accepted):
            for name in ("features", "thresholds", "signs", "cond_mask", "rule_mask"):
                np.testing.assert_array_equal(np.asarray(getattr(new, name)), np.asarray(getattr(ensemble, name)))
    if kind == "squared":
        # with replacement switched off a full ensemble keeps its rules and only refits
        frozen, info_off = jitted_boost(kind, False)[0](ensemble, batch)
        assert not bool(info_off.accepted)
        np.testing.assert_array_equal(np.asarray(frozen.cond_mask), np.asarray(ensemble.cond_mask))
        assert float(loss(frozen, batch)) <= before + 1e-12 * abs(before)


def test_a_replacement_refits_the_previous_and_the_grown_ensemble_only():
    """The replacement path refits twice (the ensemble as it is, and with the new rule), not the
    reduced ensemble before the search (boosting's module docstring): two Newton refits, each one
    ``eigh`` in its loop, in the step's program; a grow-only step has one."""
    batch = boost_batch("pg", seed=0)
    ensemble = float64_ensemble(2, 3, 2)
    for grow_only, refits in ((False, 2), (True, 1)):
        cfg = boosting.SearchConfig(reg=0.01, newton_steps=4, grow_only=grow_only)
        jaxpr = jax.make_jaxpr(lambda e, b, c=cfg: boosting.boost_step(e, b, LOSSES["pg"], c))(ensemble, batch)
        assert primitive_counts(jaxpr.jaxpr)["eigh"] == refits, grow_only
