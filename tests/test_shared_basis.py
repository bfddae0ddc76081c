"""Shared rule basis (``rule_basis = "shared"``): the multi-output OGB objective and the refit over
``W`` against brute force, the reduction to today's OGB with one output, the boosting step's
invariant (the same rule in every action's row), and a jitted, vmapped NSAC run."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
from hypothesis import example, given, settings
from hypothesis import strategies as st
from test_ogb import EPS, N, candidates, explicit_projector, make_problem

from nsac_jax.core import boosting, ogb, propositions, refit
from nsac_jax.core.rules import empty_ensemble, logits
from nsac_jax.learning.config import NSACConfig
from nsac_jax.learning.nsac import make_train, make_trainer
from nsac_jax.policies.policy import FORMAT_SHARED, RulePolicy
from nsac_jax.util.compat import enable_x64


@pytest.fixture
def x64():
    """Float64 for the brute-force comparisons (the training run stays float32)."""
    with enable_x64(True):
        yield


def brute_multi_value(q, parent_count, g_perp, project):
    """The multi-output objective of one 0/1 extent q [n] from its definition: the square root of
    the drop of ``||G_perp - q_perp v^T||_F^2`` at the least-squares ``v [A]``, times
    ``||q_perp|| / (||q_perp|| + eps)``; -inf where OGB rejects the candidate."""
    c = q.sum()
    if c == 0 or c == parent_count:
        return -np.inf
    q_perp = project(q)
    norm = np.linalg.norm(q_perp)
    if norm**2 <= 1e-9 * max(c, 1.0) or norm <= EPS:
        return -np.inf
    v = np.linalg.lstsq(q_perp[:, None], g_perp, rcond=None)[0]  # [1, A]
    drop = np.sum(g_perp**2) - np.sum((g_perp - q_perp[:, None] @ v) ** 2)
    return np.sqrt(max(drop, 0.0)) * norm / (norm + EPS)


@functools.cache
def _jitted():
    def setup(outputs, mask, g):
        basis = ogb.orthonormal_basis(outputs, mask, jnp.ones(outputs.shape[0], outputs.dtype))
        return basis, ogb.project_off(basis, g)

    def scores(extent, g_perp, basis, x, props):
        return ogb.refinement_scores(extent, ogb.search_statistics(g_perp, basis), ogb.candidate_extents(x, props),
                                     props, EPS)

    def greedy(x, g_perp, basis, props, c):
        return ogb.greedy_search(ogb.SearchProblem(x, g_perp, basis, jnp.ones(x.shape[0], x.dtype), props, EPS, c))

    return jax.jit(setup), jax.jit(scores), jax.jit(greedy, static_argnums=4)


def multi_problem(seed, num_a):
    x, props, outputs, mask, g = make_problem(seed)
    rng = np.random.default_rng(seed + 7)
    big_g = np.stack([g * rng.uniform(-1, 1) + rng.standard_normal(N) for _ in range(num_a)], 1)
    return x, props, outputs, mask, big_g


@pytest.mark.usefixtures("x64")
@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), num_a=st.sampled_from([2, 3, 5]), restricted=st.booleans())
def test_multi_output_objective_equals_brute_force(seed, num_a, restricted):
    x, props, outputs, mask, big_g = multi_problem(seed, num_a)
    setup, scores_fn, _ = _jitted()
    basis, g_perp = setup(jnp.asarray(outputs), jnp.asarray(mask), jnp.asarray(big_g))
    project = explicit_projector(outputs, mask)
    g_perp_ref = np.stack([project(big_g[:, a]) for a in range(num_a)], 1)
    np.testing.assert_allclose(np.asarray(g_perp), g_perp_ref, atol=1e-10)
    extent = (x[:, 0] >= np.median(x[:, 0])).astype(float) if restricted else np.ones(N)
    got = np.asarray(scores_fn(jnp.asarray(extent), g_perp, basis, jnp.asarray(x), props)).reshape(-1)
    want = np.array([brute_multi_value(extent * test, extent.sum(), g_perp_ref, project) if valid else -np.inf
                     for _, _, _, valid, test in candidates(x, props)])
    np.testing.assert_array_equal(np.isfinite(got), np.isfinite(want))
    finite = np.isfinite(want)
    np.testing.assert_allclose(got[finite], want[finite], rtol=1e-8, atol=1e-12)
    root = brute_multi_value(extent, np.inf, g_perp_ref, project)
    got_root = float(ogb.conjunction_score(jnp.asarray(extent), g_perp, basis, EPS))
    assert np.isclose(got_root, root, rtol=1e-8) if np.isfinite(root) else got_root == -np.inf


@pytest.mark.usefixtures("x64")
@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), num_a=st.sampled_from([2, 3]))
def test_greedy_single_condition_is_the_brute_force_best(seed, num_a):
    """With one condition, the greedy search returns the best candidate of all (by brute force)."""
    x, props, outputs, mask, big_g = multi_problem(seed, num_a)
    setup, _, greedy = _jitted()
    basis, g_perp = setup(jnp.asarray(outputs), jnp.asarray(mask), jnp.asarray(big_g))
    project = explicit_projector(outputs, mask)
    g_perp_ref = np.stack([project(big_g[:, a]) for a in range(num_a)], 1)
    best = max(brute_multi_value(test.astype(float), np.inf, g_perp_ref, project) if valid else -np.inf
               for _, _, _, valid, test in candidates(x, props))
    root = brute_multi_value(np.ones(N), np.inf, g_perp_ref, project)
    conj = greedy(jnp.asarray(x), g_perp, basis, props, 1)
    assert np.isclose(float(conj.score), max(best, root), rtol=1e-8)


@pytest.mark.usefixtures("x64")
@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_one_output_reduces_to_todays_objective_exactly(seed):
    x, props, outputs, mask, g = make_problem(seed)
    setup, scores_fn, greedy = _jitted()
    basis, g_perp = setup(jnp.asarray(outputs), jnp.asarray(mask), jnp.asarray(g))
    extent = jnp.asarray((x[:, 1] <= np.median(x[:, 1])).astype(float))
    one = scores_fn(extent, g_perp, basis, jnp.asarray(x), props)
    column = scores_fn(extent, g_perp[:, None], basis, jnp.asarray(x), props)
    np.testing.assert_array_equal(np.asarray(one), np.asarray(column))
    a, b = greedy(jnp.asarray(x), g_perp, basis, props, 3), greedy(jnp.asarray(x), g_perp[:, None], basis, props, 3)
    for u, v in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(u), np.asarray(v))


# ---------------------------------------------------------------------------------------------
# Refit over W.


def cross_entropy(score, y):
    return -jax.nn.log_softmax(score)[y]


# one compile for every example (an un-jitted refit re-traces its loops on each call)
jitted_refit = jax.jit(refit.newton_refit, static_argnames=("sample_loss", "num_steps"))


def shared_outputs(rng, n, k):
    x = rng.standard_normal((n, 3))
    out = np.ones((n, k))
    for j in range(k):
        f, t = rng.integers(3), rng.uniform(-1, 1)
        out[:, j] *= (x[:, f] <= t) if rng.uniform() < 0.5 else (x[:, f] >= t)
    return out


@pytest.mark.usefixtures("x64")
@settings(max_examples=4, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), num_a=st.sampled_from([2, 3]))
@example(seed=3747783, num_a=2)   # the two forms stop 8.7e-9 apart (see the last assertion)
def test_refit_over_w_equals_brute_force_minimum(seed, num_a):
    rng = np.random.default_rng(seed)
    n, k, reg = 150, 5, 0.5
    q = shared_outputs(rng, n, k)
    y = rng.integers(0, num_a, n)
    weight = rng.uniform(0.5, 1.5, n)
    mask = np.broadcast_to(rng.uniform(size=k) < 0.8, (num_a, k))
    got = jitted_refit(jnp.zeros((num_a, k)), jnp.asarray(mask), jnp.asarray(q[:, None]), cross_entropy,
                       jnp.asarray(y), jnp.asarray(weight), reg, 40)

    def objective(flat):  # written out in numpy, over the used columns of W only
        w = np.zeros((num_a, k))
        w[mask] = flat
        f = q @ w.T
        logp = f - np.log(np.exp(f - f.max(1, keepdims=True)).sum(1, keepdims=True)) - f.max(1, keepdims=True)
        return -np.sum(weight * logp[np.arange(n), y]) + 0.5 * reg * np.sum(w**2)

    best = scipy.optimize.minimize(objective, np.zeros(int(mask.sum())), method="BFGS", options={"gtol": 1e-10})
    want = np.zeros((num_a, k))
    want[mask] = best.x
    np.testing.assert_allclose(np.asarray(got), want, atol=1e-5)
    # The same refit as on per-action outputs that repeat the shared ones for every action. Both stop
    # where no step lowers the float64 loss (~100 here, resolution ~1e-14), which pins w only to
    # ~sqrt(1e-14 / curvature) ~ 1e-8 (seed 3747783 stops 8.7e-9 apart): 1e-7, not 1e-10.
    tiled = jitted_refit(jnp.zeros((num_a, k)), jnp.asarray(mask), jnp.asarray(np.repeat(q[:, None], num_a, 1)),
                         cross_entropy, jnp.asarray(y), jnp.asarray(weight), reg, 40)
    np.testing.assert_allclose(np.asarray(got), np.asarray(tiled), atol=1e-7)


@pytest.mark.usefixtures("x64")
def test_one_newton_step_assembles_the_autodiff_hessian():
    """The closed-form shared-output gradient and Hessian give the Newton step of the full
    autodiff Hessian of the loss in W (strictly convex: no clipping, full step accepted)."""
    rng = np.random.default_rng(3)
    n, k, num_a, reg = 80, 4, 3, 1.0
    q = jnp.asarray(shared_outputs(rng, n, k))
    y = jnp.asarray(rng.integers(0, num_a, n))
    weight = jnp.ones(n)
    mask = jnp.ones((num_a, k), bool)
    w0 = jnp.asarray(rng.standard_normal((num_a, k)) * 0.1)
    loss = lambda w: refit.total_loss(w, mask, q[:, None], cross_entropy, y, weight, reg)  # noqa: E731
    g, h = jax.grad(loss)(w0).reshape(-1), jax.hessian(loss)(w0).reshape(num_a * k, num_a * k)
    want = w0 - jnp.linalg.solve(h, g).reshape(num_a, k)
    got = refit.newton_refit(w0, mask, q[:, None], cross_entropy, y, weight, reg, 1)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), atol=1e-10)


# ---------------------------------------------------------------------------------------------
# Boosting step with a shared basis.


def squared(score, y):
    return jnp.sum((y - score) ** 2)


def boost_batch(seed, num_a, n=200, d=3):
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((n, d))
    y = np.stack([np.sin(2 * x[:, 0] + a) + (x[:, 1] > 0.3 * a) for a in range(num_a)], 1)
    xj, weight = jnp.asarray(x), jnp.ones(n)
    return boosting.Batch(xj, jnp.asarray(y + 0.1 * rng.standard_normal(y.shape)), weight,
                          propositions.quantile_thresholds(xj, 6, weight))


def float64_ensemble(a, k, c):
    e = empty_ensemble(a, k, c)
    return e.replace(thresholds=e.thresholds.astype(jnp.float64), weights=e.weights.astype(jnp.float64))


@pytest.mark.usefixtures("x64")
def test_one_action_shared_step_equals_per_action_step():
    batch = boost_batch(0, 1)
    steps = {shared: jax.jit(lambda e, b, s=shared: boosting.boost_step(e, b, squared, boosting.SearchConfig(shared=s)))
             for shared in (False, True)}
    ens = {s: float64_ensemble(1, 3, 2) for s in steps}
    for _ in range(5):  # 3 adds, then replacements
        for s in steps:
            ens[s], _ = steps[s](ens[s], batch)
        for u, v in zip(jax.tree.leaves(ens[False]), jax.tree.leaves(ens[True])):
            np.testing.assert_allclose(np.asarray(u), np.asarray(v), rtol=1e-10, atol=1e-12)


@pytest.mark.usefixtures("x64")
@pytest.mark.parametrize("num_a", [2, 3])
def test_shared_step_keeps_one_rule_per_slot_and_never_raises_the_loss(num_a):
    batch = boost_batch(1, num_a)
    cfg = boosting.SearchConfig(shared=True, reg=0.1)
    step = jax.jit(lambda e, b: boosting.boost_step(e, b, squared, cfg))
    ens = float64_ensemble(num_a, 3, 2)
    previous = np.inf
    for i in range(7):
        ens, info = step(ens, batch)
        for leaf in (ens.features, ens.thresholds, ens.signs, ens.cond_mask, ens.rule_mask):
            np.testing.assert_array_equal(np.asarray(leaf), np.broadcast_to(np.asarray(leaf[:1]), leaf.shape))
        assert int(ens.rule_mask[0].sum()) == min(i + 1, 3)
        loss = float(boosting.ensemble_loss(ens, batch, squared, cfg.reg, shared=True))
        assert loss <= previous + 1e-9 * abs(loss)
        previous = loss
    # the first rule is the brute-force best single condition for the gradient columns at W = 0
    first, _ = step(float64_ensemble(num_a, 3, 1), batch)
    g = np.asarray(jax.vmap(jax.grad(squared))(jnp.zeros((200, num_a)), batch.targets))
    x = np.asarray(batch.x)
    props = jax.device_get(batch.props)
    best = -np.inf
    for j in range(x.shape[1]):
        for t, le_ok, ge_ok in zip(props.thresholds[j], props.le_valid[j], props.ge_valid[j]):
            for ok, q in ((le_ok, x[:, j] <= t), (ge_ok, x[:, j] >= t)):
                if ok and 0 < q.sum() < len(q):
                    best = max(best, np.linalg.norm(g.T @ q) / (np.sqrt(q.sum()) + cfg.eps))
    conj_q = np.ones(len(x), bool)
    f, t, s = (np.asarray(first.features[0, 0, 0]), np.asarray(first.thresholds[0, 0, 0]), np.asarray(first.signs[0, 0, 0]))
    conj_q &= s * x[:, f] <= s * t
    assert np.isclose(np.linalg.norm(g.T @ conj_q) / (np.sqrt(conj_q.sum()) + cfg.eps), best, rtol=1e-9)


@pytest.mark.usefixtures("x64")
@pytest.mark.parametrize("shared,fixed_slots", [(False, 1), (True, 0)])  # each basis, each fixed-slot setting
def test_carried_rule_outputs_are_those_of_the_returned_ensemble(shared, fixed_slots):
    """``StepInfo.outputs`` (only the changed slots re-evaluated) equals ``outputs_for`` of the
    ensemble the step returns, through accepted and refused replacements (slot 0 fixed or not),
    when carried from step to step; and the step is the same whether they are carried or not."""
    num_a = 3
    batch = boost_batch(2, num_a, n=150)
    cfg = boosting.SearchConfig(shared=shared, fixed_slots=fixed_slots, reg=0.1)
    step = jax.jit(lambda e, o, refuse: boosting.boost_step(e, batch, squared, cfg, lambda _: ~refuse, o))
    fresh = jax.jit(lambda e, refuse: boosting.boost_step(e, batch, squared, cfg, lambda _: ~refuse))
    # a full ensemble of random rules, which replacements improve on (one of them has no condition)
    rng = np.random.default_rng(0)
    f, t = rng.integers(0, 3, (num_a, 3, 2)), rng.standard_normal((num_a, 3, 2)) * 2 + 2
    sign, cm = rng.choice([-1.0, 1.0], (num_a, 3, 2)), rng.random((num_a, 3, 2)) < 0.7
    cm[:, 0] = False
    if shared:
        f, t, sign, cm = (np.broadcast_to(v[:1], v.shape) for v in (f, t, sign, cm))
    ens = float64_ensemble(num_a, 3, 2)
    ens = ens.replace(features=jnp.asarray(f, ens.features.dtype), thresholds=jnp.asarray(t),
                      signs=jnp.asarray(sign, ens.signs.dtype), cond_mask=jnp.asarray(cm),
                      rule_mask=jnp.ones((num_a, 3), bool))
    outputs = boosting.outputs_for(ens, batch.x, shared)
    accepted = []
    for i in range(8):
        refuse = jnp.asarray(i == 5)   # a replacement the caller's condition turns down
        carried, info = step(ens, outputs, refuse)
        again, _ = fresh(ens, refuse)
        for x, y in zip(jax.tree.leaves(carried), jax.tree.leaves(again)):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        expected = boosting.outputs_for(carried, batch.x, shared)
        assert info.outputs.dtype == expected.dtype and info.outputs.shape == expected.shape
        np.testing.assert_array_equal(np.asarray(info.outputs), np.asarray(expected))
        accepted.append(bool(info.accepted))
        ens, outputs = carried, info.outputs
    assert not accepted[5] and any(accepted[:5]), accepted  # replacements kept and refused


# ---------------------------------------------------------------------------------------------
# NSAC with a shared basis: jitted, vmapped; the policy file is nsac-policy/2 and exact.


@pytest.mark.slow
def test_jitted_vmapped_shared_training_run_on_cartpole(tiny):
    config = NSACConfig(env="CartPole-v1", rule_basis="shared", **tiny(4, num_rules=3, critic_epochs=1))
    train = jax.jit(jax.vmap(make_train(config)))
    keys = jax.random.split(jax.random.key(0), 2)
    result, again = train(keys), train(keys)
    np.testing.assert_array_equal(np.asarray(result.ensemble.weights), np.asarray(again.ensemble.weights))
    ens = result.ensemble
    for leaf in (ens.features, ens.thresholds, ens.signs, ens.cond_mask, ens.rule_mask):
        np.testing.assert_array_equal(np.asarray(leaf), np.broadcast_to(np.asarray(leaf[:, :1]), leaf.shape))
    assert np.all(np.asarray(result.metrics["rules"]) <= 3)
    assert np.all(np.asarray(result.metrics["finite"]))
    trainer = make_trainer(config)
    states = np.random.default_rng(0).uniform(-0.3, 0.3, (500, 4)).astype(np.float32)
    for seed in range(2):
        one = jax.tree.map(lambda leaf: leaf[seed], result.state)
        data = trainer.policy_json(one)
        policy = RulePolicy.from_dict(data)
        weighted = np.any(np.asarray(one.ensemble.weights) != 0, axis=0) & np.asarray(one.ensemble.rule_mask[0])
        assert data["format"] == FORMAT_SHARED and len(data["rules"]) == int(weighted.sum())
        want = np.asarray(logits(one.ensemble, jnp.asarray(states)))
        np.testing.assert_allclose(policy.logits(states), want, rtol=1e-6, atol=1e-6)
        np.testing.assert_array_equal(policy.act(states), np.asarray(trainer.greedy(one, jnp.asarray(states))))


def test_rule_basis_is_validated():
    with pytest.raises(ValueError, match="rule_basis"):
        NSACConfig(rule_basis="both")
