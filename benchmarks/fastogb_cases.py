"""Shared data generator for comparisons with the OGB authors' package fastogb."""

import numpy as np

from nsac_jax.core.ogb import tie_tolerance

TIE_GAP = 2 * tie_tolerance(np.float64)
"""Relative objective gap at a parting (``parting_rule``) up to which it is a tie: the search
counts scores within ``tie_tolerance`` of the best as tied; twice that for the recomputation."""


def make_data(n: int, d: int, seed: int):
    """X [n, d] standard normal; a nonlinear target for squared loss and +-1 labels for logistic."""
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((n, d))
    f = np.sin(2 * x[:, 0]) + 0.5 * x[:, 1 % d] ** 2
    if d >= 4:
        f = f + 0.8 * np.where(x[:, 2] > 0, x[:, 3], -x[:, 3])
    if d >= 6:
        f = f + 0.3 * x[:, 4] * x[:, 5]
    y_sq = f + 0.3 * rng.standard_normal(n)
    y_log = np.where(rng.uniform(size=n) < 1 / (1 + np.exp(-2 * (f - 0.5))), 1.0, -1.0)
    return x, y_sq, y_log


def fastogb_fit(x, y, loss: str, num_rules: int, reg: float):
    from fastogb import FullyCorrective, GeneralRuleBoostingEstimator, OrthogonalBoostingObjective

    model = GeneralRuleBoostingEstimator(
        num_rules=num_rules, objective_function=OrthogonalBoostingObjective,
        weight_update_method=FullyCorrective(), loss=loss, reg=reg, search="greedy",
        objective_params={"epsilon": 1e-4},
    )
    model.fit(x, y)
    return model


def ensemble_extents(ensemble, x: np.ndarray) -> np.ndarray:
    """Rule outputs [n, K] (bool) of a single-output ensemble ([1, K, C] arrays, e.g. a
    ``RuleModel.ensemble``), evaluated in numpy float64."""
    f, t, s, cm = (np.asarray(a)[0] for a in (ensemble.features, ensemble.thresholds, ensemble.signs,
                                              ensemble.cond_mask))
    tests = s[None] * x[:, f] <= s[None] * t[None]  # [n, K, C]
    return np.all(tests | ~cm[None], axis=-1) & np.asarray(ensemble.rule_mask)[0][None]


def fastogb_extents(model, x: np.ndarray) -> np.ndarray:
    """Rule outputs [n, K] (bool) of a fitted fastogb model."""
    columns = []
    for rule in model.rules_:
        holds = np.ones(x.shape[0], bool)
        for p in rule.q.props:
            v = x[:, p.column_index]
            c = float(p.constraint.value)
            holds &= (v <= c) if p.constraint.op == "<=" else (v >= c)
        columns.append(holds)
    return np.stack(columns, 1)


def ensemble_conditions(ensemble, k: int) -> list[tuple[int, float, float]]:
    """Rule ``k``'s conditions of a single-output ensemble, in the order the search added them:
    (feature, sign, threshold), the test ``sign * x_feature <= sign * threshold``."""
    f, t, s, cm = (np.asarray(a)[0, k] for a in (ensemble.features, ensemble.thresholds, ensemble.signs,
                                                 ensemble.cond_mask))
    return [(int(f[c]), float(s[c]), float(t[c])) for c in np.flatnonzero(cm)]


def fastogb_conditions(model, k: int) -> list[tuple[int, float, float]]:
    """Rule ``k``'s conditions of a fitted fastogb model, in the same form, in the order fastogb
    stores them: sorted by their text (its ``Conjunction`` sorts them), not the search's order
    (``search_order`` recovers that)."""
    return [(p.column_index, 1.0 if p.constraint.op == "<=" else -1.0, float(p.constraint.value))
            for p in model.rules_[k].q.props]


def _refit_gradient(q: np.ndarray, y: np.ndarray, loss: str, reg: float) -> np.ndarray:
    """Per-sample gradient [n] of the loss at the exact refit of rule outputs q [n, k] (float64
    Newton on ``sum_i l_i + (reg/2)||w||^2``, the fit's objective)."""
    w = np.zeros(q.shape[1])
    for _ in range(100 if q.shape[1] else 0):
        s = q @ w
        if loss == "squared":
            d1, d2 = 2.0 * (s - y), np.full_like(s, 2.0)
        else:
            p = 1.0 / (1.0 + np.exp(y * s))  # sigmoid(-y s)
            d1, d2 = -y * p, p * (1.0 - p)
        grad = q.T @ d1 + reg * w
        step = np.linalg.solve(q.T @ (q * d2[:, None]) + reg * np.eye(q.shape[1]), grad)
        w = w - step
        if np.max(np.abs(step)) < 1e-14:
            break
    s = q @ w
    return 2.0 * (s - y) if loss == "squared" else -y / (1.0 + np.exp(y * s))


def next_rule_objective(prefix: np.ndarray, y: np.ndarray, loss: str, reg: float, eps: float = 1e-4):
    """The OGB objective of a next rule after the rules with 0/1 outputs ``prefix`` [n, k], in
    float64 numpy: ``q [n] -> |g_perp . q| / (||q_perp|| + eps)``, ``g`` the loss's gradient at
    the exact refit of ``prefix``, ``_perp`` off its span."""
    g = _refit_gradient(prefix, y, loss, reg)
    basis = np.linalg.qr(prefix)[0] if prefix.shape[1] else np.zeros((len(y), 0))
    g_perp = g - basis @ (basis.T @ g)

    def objective(q: np.ndarray) -> float:
        q_perp = q - basis @ (basis.T @ q)
        return float(abs(g_perp @ q) / (np.sqrt(q_perp @ q_perp) + eps))

    return objective


def parting_rule(ensemble, model, x: np.ndarray, y: np.ndarray, loss: str, reg: float,
                 eps: float = 1e-4) -> dict | None:
    """Where our fit's greedy OGB path (its ``[1, K, C]`` ensemble) and fastogb's (``model``)
    part on the data ``x`` [n, d], ``y`` [n], and the objective of each side's rule there,
    computed in float64 numpy from their common prefix.

    The first ``k`` whose extents differ is the parting: -> ``{"rule": k, "ours": objective,
    "reference": objective, "relative_gap": (reference - ours) / reference}``, or None where every
    rule is the same. Two valid greedy paths part only at a tie, a relative gap at rounding level:
    typically two extents that differ by a vector in the span of the earlier rules (the same
    objective; with ``reg`` > 0 not the same refit, so the later rules may differ too).

    It also says where the two conjunction searches part: ``search_depth`` (the first condition that differs, or
    that only one side added) and ``step_gap``, the relative gap between the two sides'
    objectives right after that step (a side that stopped keeps its parent's). A greedy search
    that parts there at a tie (a step gap at rounding level) may end far apart: one side accepts
    a refinement that only ties its parent and refines on, the other stops."""
    ours, ref = ensemble_extents(ensemble, x).astype(float), fastogb_extents(model, x).astype(float)
    for k in range(ours.shape[1]):
        if np.array_equal(ours[:, k], ref[:, k]):
            continue
        objective = next_rule_objective(ref[:, :k], y, loss, reg, eps)
        mine, theirs = objective(ours[:, k]), objective(ref[:, k])
        parting = {"rule": k, "ours": mine, "reference": theirs, "relative_gap": (theirs - mine) / theirs}
        mine_conditions = ensemble_conditions(ensemble, k)
        theirs_conditions = search_order(x, fastogb_conditions(model, k), objective, mine_conditions)
        parting.update(_search_parting(x, mine_conditions, theirs_conditions, objective))
        return parting
    return None


def search_order(x: np.ndarray, conditions: list, objective, prefer: list = ()) -> list:
    """A greedy conjunction's ``conditions`` (as ``ensemble_conditions`` gives them) in the order
    the search added them, recovered by replaying it on ``x`` [n, d]: each step takes, of the
    conditions left, the one whose extent (with those taken so far) has the highest
    ``objective``; within ``TIE_GAP`` of it, one in ``prefer`` (our side's conditions) if any.
    Each greedy step took the best of all candidates, so in particular of the conditions left:
    the replay takes it, or one tied with it (the same objective after that step)."""
    extent, left, order = np.ones(x.shape[0]), list(conditions), []
    while left:
        values = [objective(extent * (s * x[:, f] <= s * t)) for f, s, t in left]
        best = max(values)
        tied = [c for c, v in zip(left, values) if v >= best - TIE_GAP * abs(best)]
        pick = next((c for c in tied if c in prefer), tied[0])
        f, s, t = pick
        order.append(pick)
        left.remove(pick)
        extent = extent * (s * x[:, f] <= s * t)
    return order


def _search_parting(x, ours: list, theirs: list, objective) -> dict:
    """First depth where two conjunctions' conditions differ, and the relative gap of the two
    sides' objectives after that step (``parting_rule``)."""
    depth = 0
    while depth < min(len(ours), len(theirs)) and ours[depth] == theirs[depth]:
        depth += 1

    def value_after(conds):
        extent = np.ones(x.shape[0])
        for f, s, t in conds[:depth + 1]:
            extent = extent * (s * x[:, f] <= s * t)
        return objective(extent)

    mine, their = value_after(ours), value_after(theirs)
    return {"search_depth": depth, "step_gap": (their - mine) / their}


def tie(parting: dict | None) -> bool:
    """Whether the paths part at a tie (``parting_rule``): between the two rules, or at the step
    where their conjunction searches part."""
    return parting is not None and (abs(parting["relative_gap"]) <= TIE_GAP
                                    or abs(parting.get("step_gap", np.inf)) <= TIE_GAP)
