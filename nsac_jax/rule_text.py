"""Host-side rules: read them out of padded tensors, simplify them exactly, print them.

A ``Rule`` is a weight and a conjunction of ``Condition``s (``x[feature] <= t`` or
``x[feature] >= t``); an empty conjunction always holds. ``simplify`` merges conditions on one
feature into a single interval (the tightest bound of each direction) and sorts by feature: it
never changes which states a rule holds for.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from nsac_jax.rules import RuleEnsemble


@dataclasses.dataclass(frozen=True)
class Condition:
    feature: int
    op: str  # "<=" or ">="
    threshold: float

    def holds(self, x: np.ndarray) -> np.ndarray:
        """Whether the condition holds for states x [N, d] (compared in float32) -> [N]."""
        value = np.asarray(x, np.float32)[..., self.feature]
        t = np.float32(self.threshold)
        return value <= t if self.op == "<=" else value >= t


@dataclasses.dataclass(frozen=True)
class Rule:
    weight: float
    conditions: tuple[Condition, ...]

    def holds(self, x: np.ndarray) -> np.ndarray:
        """Whether every condition holds. x [N, d] -> bool [N]."""
        result = np.ones(np.asarray(x).shape[:-1], bool)
        for condition in self.conditions:
            result &= condition.holds(x)
        return result


def ensemble_rules(ensemble: RuleEnsemble, action: int = 0) -> list[Rule]:
    """The used rules of one action's ensemble, in slot order, exactly as stored."""
    features = np.asarray(ensemble.features[action])
    thresholds = np.asarray(ensemble.thresholds[action], np.float32)
    signs = np.asarray(ensemble.signs[action])
    cond_mask = np.asarray(ensemble.cond_mask[action])
    weights = np.asarray(ensemble.weights[action], np.float32)
    rules = []
    for k in np.flatnonzero(np.asarray(ensemble.rule_mask[action])):
        conditions = tuple(
            Condition(int(features[k, c]), "<=" if signs[k, c] > 0 else ">=", float(thresholds[k, c]))
            for c in np.flatnonzero(cond_mask[k])
        )
        rules.append(Rule(float(weights[k]), conditions))
    return rules


def simplify(rule: Rule) -> Rule:
    """Merge conditions on the same feature into one interval; sorted by feature."""
    lower: dict[int, float] = {}
    upper: dict[int, float] = {}
    for c in rule.conditions:
        if c.op == "<=":
            upper[c.feature] = min(upper.get(c.feature, np.inf), c.threshold)
        else:
            lower[c.feature] = max(lower.get(c.feature, -np.inf), c.threshold)
    conditions = []
    for feature in sorted(set(lower) | set(upper)):
        if feature in lower:
            conditions.append(Condition(feature, ">=", lower[feature]))
        if feature in upper:
            conditions.append(Condition(feature, "<=", upper[feature]))
    return Rule(rule.weight, tuple(conditions))


def format_number(value: float, digits: int | None = None) -> str:
    """Shortest text that reads back as the same float32, or ``digits`` significant digits."""
    if digits is None:
        return np.format_float_positional(np.float32(value), unique=True, trim="-")
    return f"{value:.{digits}g}"


def format_conditions(
    conditions: Sequence[Condition], feature_names: Sequence[str], digits: int | None = None
) -> str:
    """``x3 >= 0.59 & x0 <= 0.4``; merged bounds of one feature print as ``a <= x <= b``."""
    if not conditions:
        return "always"
    parts: list[str] = []
    i = 0
    while i < len(conditions):
        c = conditions[i]
        name = feature_names[c.feature]
        nxt = conditions[i + 1] if i + 1 < len(conditions) else None
        if c.op == ">=" and nxt is not None and nxt.feature == c.feature and nxt.op == "<=":
            parts.append(
                f"{format_number(c.threshold, digits)} <= {name} <= {format_number(nxt.threshold, digits)}"
            )
            i += 2
            continue
        parts.append(f"{name} {c.op} {format_number(c.threshold, digits)}")
        i += 1
    return " & ".join(parts)


def format_rule(rule: Rule, feature_names: Sequence[str], digits: int | None = None) -> str:
    """``+4.5606 if x3 >= 0.59 & x0 <= 0.4``."""
    return f"{rule.weight:+.4f} if {format_conditions(rule.conditions, feature_names, digits)}"
