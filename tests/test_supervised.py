"""Supervised rule learner: fastogb parity, input validation, vmapped fits, printing, simplify."""

import os
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import nsac_jax
from benchmarks.fastogb_cases import (
    TIE_GAP,
    ensemble_conditions,
    ensemble_extents,
    fastogb_extents,
    fastogb_fit,
    make_data,
    next_rule_objective,
    parting_rule,
    search_order,
    tie,
)
from nsac_jax.core import rules as rules_lib
from nsac_jax.core.rule_text import Condition, Rule, ensemble_rules, format_rule, simplify
from nsac_jax.core.supervised import RuleModel, make_fit
from nsac_jax.util.compat import enable_x64

# (seed, n, d, loss) cases against fastogb. Exact ties are common: two candidates whose extents
# differ by a vector in the span of the earlier rules have the same objective in exact
# arithmetic. fastogb breaks them by the rounding of its sequential sums; ours counts scores within
# ``ogb.tie_tolerance`` as tied and takes the smallest support (and a refinement must beat its
# parent by more than that). So the paths agree to rounding up to the first rule where they part,
# and part only at such a tie (``benchmarks.fastogb_cases.parting_rule``): on the cases below
# 17 of 20 agree on all 12 rules (three part at a tie at rule 7, a relative gap of 0 to 5e-16).
# (The split by loss is the earlier selection of cases whose paths matched fastogb's to the end;
# kept as the case set.)
BOTH_LOSSES = [(0, 2000, 6), (1, 1000, 4), (1, 5000, 8), (2, 1000, 4), (2, 2000, 6),
               (2, 10000, 10), (3, 10000, 10)]
LOGISTIC_ONLY = [(0, 1000, 4)]
SQUARED_ONLY = [(0, 500, 2), (0, 5000, 8), (0, 10000, 10), (3, 1000, 4), (3, 2000, 6)]
ALL_CASES = ([(s, n, d, "squared") for s, n, d in BOTH_LOSSES + SQUARED_ONLY]
             + [(s, n, d, "logistic") for s, n, d in BOTH_LOSSES + LOGISTIC_ONLY])
# Every (n, d, loss) costs one compilation (~4 s here), so the default run covers seeds 0-3,
# n 500-10,000, d 2-10 and both losses with 7 of them; NSAC_FULL_PARITY=1 runs all 20 cases.
DEFAULT_CASES = [
    (0, 500, 2, "squared"),
    (1, 1000, 4, "squared"), (2, 1000, 4, "squared"), (3, 1000, 4, "squared"),
    (0, 1000, 4, "logistic"), (1, 1000, 4, "logistic"), (2, 1000, 4, "logistic"),
    (0, 2000, 6, "logistic"), (2, 2000, 6, "logistic"),
    (0, 5000, 8, "squared"), (1, 5000, 8, "squared"),
    (2, 10000, 10, "squared"), (3, 10000, 10, "logistic"),
]
PARITY_CASES = ALL_CASES if os.environ.get("NSAC_FULL_PARITY") == "1" else DEFAULT_CASES
NUM_RULES = 12
MAX_CONDITIONS = 16  # fastogb's greedy search has no depth limit


@pytest.mark.parametrize("seed,n,d,loss", PARITY_CASES, ids=lambda v: str(v))
def test_fastogb_parity(seed, n, d, loss):
    pytest.importorskip("fastogb")
    x, y_sq, y_log = make_data(n, d, seed)
    y = y_sq if loss == "squared" else y_log
    ours = nsac_jax.fit_rule_ensemble(x, y, num_rules=NUM_RULES, loss=loss, reg=1.0,
                                      max_conditions=MAX_CONDITIONS)
    ref = fastogb_fit(x, y, loss, NUM_RULES, 1.0)
    ref_risk = np.asarray(ref.loss_history_)
    assert ref_risk.shape == (NUM_RULES,) and ours.risk_path.shape == (NUM_RULES,)
    ours_ext, ref_ext = ensemble_extents(jax.device_get(ours.ensemble), x), fastogb_extents(ref, x)
    parting = parting_rule(jax.device_get(ours.ensemble), ref, x, y, loss, 1.0)
    agree = NUM_RULES if parting is None else parting["rule"]
    # The same path (rules equal, or a structural tie that keeps the span) up to the parting ...
    rel = np.abs(ours.risk_path - ref_risk) / np.abs(ref_risk)
    assert np.max(rel[:agree], initial=0.0) < 1e-6, (agree, rel, ours.risk_path, ref_risk)
    if parting is not None:
        # ... and there both rules are greedy choices of the same objective, or the two conjunction
        # searches part at a tie: not a worse rule
        assert tie(parting), parting
    ref_w = np.array([r.y for r in ref.rules_])
    ours_w = np.asarray(ours.ensemble.weights)[0]
    if np.array_equal(ours_ext, ref_ext):
        # same rules, same weights (fastogb's logistic refit is scipy Newton-CG, good to ~1e-6)
        np.testing.assert_allclose(ours_w, ref_w, rtol=1e-5, atol=1e-5)
    # predict is the ensemble's output
    np.testing.assert_allclose(ours.predict(x), ours_ext @ ours_w, rtol=1e-12, atol=1e-12)


@pytest.fixture(scope="module")
def parity_model():
    """A model with the settings and shape of a parity case, so it costs no extra compilation."""
    x, y, _ = make_data(1000, 4, 0)
    return x, nsac_jax.fit_rule_ensemble(x, y, num_rules=NUM_RULES, max_conditions=MAX_CONDITIONS)


def test_search_order_recovers_the_greedy_order_from_sorted_conditions(parity_model):
    """fastogb keeps a rule's conditions sorted by their text; ``search_order`` replays the greedy
    search to put them back in the order it added them. On our own fit, whose order is known,
    the replay of every multi-condition rule's sorted (and reversed) conditions gives that order
    back, or one whose objective after every step is the same (a tie)."""
    x, model = parity_model
    ensemble = jax.device_get(model.ensemble)
    outputs = ensemble_extents(ensemble, x).astype(float)
    y = make_data(1000, 4, 0)[1]
    checked = 0
    for k in range(NUM_RULES):
        conditions = ensemble_conditions(ensemble, k)
        if len(conditions) < 2:
            continue
        objective = next_rule_objective(outputs[:, :k], y, "squared", 1.0)

        def path(order):
            extent, values = np.ones(len(x)), []
            for f, s, t in order:
                extent = extent * (s * x[:, f] <= s * t)
                values.append(objective(extent))
            return np.array(values)

        for shuffled in (sorted(conditions, key=str), conditions[::-1]):
            replayed = search_order(x, shuffled, objective)
            assert sorted(replayed) == sorted(conditions)
            np.testing.assert_allclose(path(replayed), path(conditions), rtol=TIE_GAP)  # a tie may swap two steps
        checked += 1
    assert checked >= 2, "the fixture's fit should have rules of several conditions"


@pytest.mark.parametrize("loss,gradient", [("squared", lambda y: -2.0 * y), ("logistic", lambda y: -y / 2.0)])
def test_first_rule_objective_needs_no_earlier_rules(loss, gradient):
    """A parting at the first rule: the objective after no rules is ``|g . q| / (sqrt|q| + eps)``
    with the gradient at score 0."""
    x, y_sq, y_log = make_data(200, 2, 0)
    y = y_sq if loss == "squared" else y_log
    q = (x[:, 0] <= 0.3).astype(float)
    expected = abs(gradient(y) @ q) / (np.sqrt(q.sum()) + 1e-4)
    assert next_rule_objective(np.zeros((200, 0)), y, loss, 1.0)(q) == pytest.approx(expected, rel=1e-12)


# ---------------------------------------------------------------------------------------------
# Validation: every bad argument raises ValueError naming it.

_X = np.random.default_rng(0).standard_normal((20, 3))
_Y = np.random.default_rng(1).standard_normal(20)


@pytest.mark.parametrize(
    "kwargs,name",
    [
        (dict(X=np.where(np.arange(60).reshape(20, 3) == 7, np.nan, _X)), "X"),
        (dict(X=np.where(np.arange(60).reshape(20, 3) == 7, np.inf, _X)), "X"),
        (dict(X=_X[:, 0]), "X"),
        (dict(X=_X[None]), "X"),
        (dict(X=np.zeros((0, 3))), "X"),
        (dict(y=_Y[:-1]), "y"),
        (dict(y=_Y[:, None]), "y"),
        (dict(y=np.where(np.arange(20) == 3, np.nan, _Y)), "y"),
        (dict(num_rules=0), "num_rules"),
        (dict(num_rules=-3), "num_rules"),
        (dict(num_rules=2.5), "num_rules"),
        (dict(loss="hinge"), "loss"),
        (dict(loss="logistic"), "y"),  # real-valued labels
        (dict(loss="logistic", y=np.where(_Y > 0, 1.0, 0.0)), "y"),  # {0, 1} labels
        (dict(search="exhaustive"), "search"),
        (dict(max_conditions=0), "max_conditions"),
        (dict(search="beam", beam_width=0), "beam_width"),
        (dict(reg=-1.0), "reg"),
        (dict(reg=float("nan")), "reg"),
        (dict(eps=0.0), "eps"),
        (dict(thresholds="deciles"), "thresholds"),
        (dict(thresholds=0), "thresholds"),
        (dict(feature_names=["a", "b"]), "feature_names"),
        (dict(precision="float16"), "precision"),
    ],
    ids=lambda v: v if isinstance(v, str) else None,
)
def test_bad_input_raises_value_error_naming_argument(kwargs, name):
    args = dict(X=_X, y=_Y, num_rules=2)
    args.update(kwargs)
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        nsac_jax.fit_rule_ensemble(**args)


def test_predict_validates_features(parity_model):
    x, model = parity_model
    with pytest.raises(ValueError, match=r"\bX\b"):
        model.predict(x[:, :2])
    with pytest.raises(ValueError, match=r"\bX\b"):
        model.predict(np.full((2, 4), np.nan))
    assert model.predict(x[:3]).shape == (3,)


# ---------------------------------------------------------------------------------------------
# A batch of independent fits by vmap equals the individual fits.


def test_vmapped_fits_equal_individual_fits():
    settings_ = dict(num_rules=NUM_RULES, loss="squared", reg=1.0, max_conditions=MAX_CONDITIONS)
    # Under vmap the reductions may round differently with the batch's size and layout, which can
    # flip an exact tie of the OGB objective (the parity data has many) and then the whole path;
    # which ties flip depends on the CPU's code generation. So the check is tie-proof: (1) in a
    # batch of 4, fit i equals fit i of a batch of 4 copies of dataset i, bit for bit (the same
    # float operations: no fit sees another's data); (2) a batch of one equals the plain fit.
    datasets = [make_data(1000, 4, seed) for seed in range(4)]
    xs = np.stack([x for x, _, _ in datasets])
    ys = np.stack([y for _, y, _ in datasets])
    fit = jax.jit(jax.vmap(make_fit(**settings_)))
    with enable_x64(True):
        batched_ens, batched_risk = jax.device_get(fit(jnp.asarray(xs), jnp.asarray(ys)))
        copies = [jax.device_get(fit(jnp.asarray(np.stack([x] * 4)), jnp.asarray(np.stack([y] * 4))))
                  for x, y, _ in datasets]
        alone = [jax.device_get(fit(jnp.asarray(x[None]), jnp.asarray(y[None]))) for x, y, _ in datasets]
    assert batched_risk.shape == (4, NUM_RULES)
    for i, (x, y, _) in enumerate(datasets):
        np.testing.assert_array_equal(batched_risk[i], copies[i][1][0])
        jax.tree.map(lambda a, b: np.testing.assert_array_equal(a[i], b[0]), batched_ens, copies[i][0])
        single = nsac_jax.fit_rule_ensemble(x, y, **settings_)
        np.testing.assert_allclose(alone[i][1][0], single.risk_path, rtol=1e-10)
        one = jax.tree.map(lambda leaf: leaf[0], alone[i][0])
        model = RuleModel(one, alone[i][1][0], "squared", single.feature_names)
        np.testing.assert_array_equal(ensemble_extents(jax.device_get(model.ensemble), x),
                                      ensemble_extents(jax.device_get(single.ensemble), x))
        np.testing.assert_allclose(np.asarray(one.weights), np.asarray(single.ensemble.weights), rtol=1e-9, atol=1e-12)
        assert str(model) == str(single)


# ---------------------------------------------------------------------------------------------
# Printing.

_NUMBER = r"-?\d+(\.\d+)?(e[+-]?\d+)?"
_NAME = r"[A-Za-z_]\w*"
_COND = rf"({_NAME} (<=|>=) {_NUMBER}|{_NUMBER} <= {_NAME} <= {_NUMBER})"
_LINE = re.compile(rf"^[+-]\d+\.\d{{4}} if (always|{_COND}( & {_COND})*)$")


def test_str_format_on_a_fitted_model(parity_model):
    x, model = parity_model
    lines = str(model).splitlines()
    assert len(lines) == NUM_RULES
    for line in lines:
        assert _LINE.match(line), line
    named = RuleModel(model.ensemble, model.risk_path, model.loss, ("a", "b", "c", "speed"))
    renamed = str(model)
    for j, name in enumerate(named.feature_names):
        renamed = re.sub(rf"\bx{j}\b", name, renamed)
    assert str(named) == renamed
    # the printed weights and thresholds are the stored ones
    for line, rule in zip(lines, ensemble_rules(model.ensemble, 0)):
        assert float(line.split(" if ")[0]) == pytest.approx(rule.weight, abs=5e-5)


def _one_rule_model(weight, conditions, d=4):
    c = max(len(conditions), 1)
    ens = rules_lib.empty_ensemble(1, 1, c)
    f = np.zeros((1, 1, c), np.int32)
    t = np.zeros((1, 1, c), np.float32)
    s = np.ones((1, 1, c), np.float32)
    m = np.zeros((1, 1, c), bool)
    for i, (feature, op, threshold) in enumerate(conditions):
        f[0, 0, i], t[0, 0, i], s[0, 0, i], m[0, 0, i] = feature, threshold, 1.0 if op == "<=" else -1.0, True
    ens = ens.replace(features=jnp.asarray(f), thresholds=jnp.asarray(t), signs=jnp.asarray(s),
                      cond_mask=jnp.asarray(m), weights=jnp.full((1, 1), weight, jnp.float32),
                      rule_mask=jnp.ones((1, 1), bool))
    return RuleModel(ens, np.zeros(1), "squared", tuple(f"x{j}" for j in range(d)))


def test_str_exact_example():
    assert str(_one_rule_model(4.5606, [(3, ">=", 0.59), (0, "<=", 0.4)])) == "+4.5606 if x3 >= 0.59 & x0 <= 0.4"
    assert str(_one_rule_model(-0.25, [])) == "-0.2500 if always"
    assert (str(_one_rule_model(1.0, [(2, ">=", -0.5), (2, "<=", -0.41)]))
            == "+1.0000 if -0.5 <= x2 <= -0.41")


# ---------------------------------------------------------------------------------------------
# simplify() never changes a rule's output.

_GRID = [-1.0, -0.5, -0.25, 0.0, 0.3, 0.5, 1.0]  # thresholds and state values share a grid: ties
_conditions = st.lists(
    st.tuples(st.integers(0, 2), st.sampled_from(["<=", ">="]), st.sampled_from(_GRID)), max_size=7
)


@settings(max_examples=200, deadline=None)
@given(conds=_conditions, weight=st.floats(-10, 10, allow_nan=False, width=32),
       seed=st.integers(0, 2**31 - 1))
def test_simplify_never_changes_output(conds, weight, seed):
    rule = Rule(float(weight), tuple(Condition(f, op, t) for f, op, t in conds))
    rng = np.random.default_rng(seed)
    grid = np.array(_GRID + [-2.0, 0.1, 2.0], np.float32)
    x = np.concatenate([rng.choice(grid, (64, 3)), rng.uniform(-2, 2, (64, 3)).astype(np.float32)])
    simple = simplify(rule)
    np.testing.assert_array_equal(simple.holds(x), rule.holds(x))
    assert simple.weight == rule.weight
    # canonical: at most one lower and one upper bound per feature, sorted by feature
    keys = [(c.feature, c.op) for c in simple.conditions]
    assert len(keys) == len(set(keys))
    assert [c.feature for c in simple.conditions] == sorted(c.feature for c in simple.conditions)
    assert _LINE.match(format_rule(simple, ["a", "b", "c"]))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_simplify_matches_rule_outputs_of_padded_ensembles(seed):
    """ensemble_rules reads out exactly what rule_outputs evaluates, simplified or not."""
    rng = np.random.default_rng(seed)
    a, k, c, d = 2, 4, 5, 3
    grid = np.array(_GRID, np.float32)
    ens = rules_lib.RuleEnsemble(
        features=jnp.asarray(rng.integers(0, d, (a, k, c)), jnp.int32),
        thresholds=jnp.asarray(rng.choice(grid, (a, k, c))),
        signs=jnp.asarray(rng.choice([-1.0, 1.0], (a, k, c)), jnp.float32),
        cond_mask=jnp.asarray(rng.uniform(size=(a, k, c)) < 0.6),
        weights=jnp.asarray(rng.standard_normal((a, k)), jnp.float32),
        rule_mask=jnp.asarray(rng.uniform(size=(a, k)) < 0.7),
    )
    x = np.concatenate([rng.choice(grid, (50, d)), rng.uniform(-1.5, 1.5, (50, d))]).astype(np.float32)
    outputs = np.asarray(rules_lib.rule_outputs(ens, jnp.asarray(x)))
    for action in range(a):
        used = np.flatnonzero(np.asarray(ens.rule_mask[action]))
        read = ensemble_rules(ens, action)
        assert len(read) == len(used)
        for rule, slot in zip(read, used):
            np.testing.assert_array_equal(rule.holds(x), outputs[:, action, slot] > 0)
            np.testing.assert_array_equal(simplify(rule).holds(x), outputs[:, action, slot] > 0)
