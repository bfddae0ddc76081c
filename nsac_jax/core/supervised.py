"""Supervised rule learner: ``fit_rule_ensemble`` fits an additive rule ensemble by OGB.

The same jitted core as the NSAC actor (``boosting.boost_step`` with one output), run
``num_rules`` times. ``make_fit`` exposes that core as a pure function of ``(x, y)`` so that a
batch of independent fits can be ``jax.vmap``-ped.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from nsac_jax.core import boosting, ogb, propositions, refit
from nsac_jax.core.rule_text import ensemble_rules, format_rule
from nsac_jax.core.rules import RuleEnsemble, empty_ensemble, logits, outputs_to_logits
from nsac_jax.util.compat import enable_x64
from nsac_jax.util.configfields import check_choice, check_float, check_int

LOSSES: dict[str, Callable] = {"squared": refit.squared_loss, "logistic": refit.logistic_loss}


def make_fit(
    num_rules: int,
    loss: str = "squared",
    reg: float = 1.0,
    search: str = "greedy",
    beam_width: int = 4,
    max_conditions: int = 3,
    thresholds: str | int = "qcut",
    eps: float = 1e-4,
    newton_steps: int = 25,
) -> Callable[[jax.Array, jax.Array], tuple[RuleEnsemble, jax.Array]]:
    """A pure, jittable ``fit(x [n, d], y [n]) -> (ensemble [1, K, C], risk_path [K])``.

    Arguments are validated by ``fit_rule_ensemble``; see it for their meaning.
    """
    cfg = boosting.SearchConfig(
        search=search, beam_width=beam_width, eps=eps, reg=reg, newton_steps=newton_steps, replacement=False,
        grow_only=True,
    )
    sample_loss = LOSSES[loss]

    def fit(x, y):
        weight = jnp.ones(x.shape[0], x.dtype)
        if thresholds == "qcut":
            props = propositions.qcut_thresholds(x, weight)
        else:
            props = propositions.quantile_thresholds(x, int(thresholds), weight)
        batch = boosting.Batch(x, y, weight, props, ogb.candidate_extents(x, props))  # once for every search
        ensemble = empty_ensemble(1, num_rules, max_conditions)
        ensemble = ensemble.replace(thresholds=ensemble.thresholds.astype(x.dtype), weights=ensemble.weights.astype(x.dtype))

        def risk(ens, outputs):
            return jnp.mean(jax.vmap(sample_loss)(outputs_to_logits(ens, outputs), y))

        return boosting.boost_steps(ensemble, batch, sample_loss, cfg, num_rules, risk)

    return fit


@functools.lru_cache(maxsize=32)
def _jitted_fit(*settings) -> Callable:
    """One compiled ``fit`` per distinct setting, reused across calls."""
    return jax.jit(make_fit(*settings))


@dataclasses.dataclass
class RuleModel:
    """A fitted single-output rule ensemble.

    ensemble: the padded tensors ([1, K, C]); risk_path: mean training loss (no penalty) after
    each added rule, [K]; feature_names: used by ``str``.
    """

    ensemble: RuleEnsemble
    risk_path: np.ndarray
    loss: str
    feature_names: tuple[str, ...]

    def predict(self, x) -> np.ndarray:
        """Ensemble output ``sum_k w_k q_k(x)`` for x [n, d] -> [n]."""
        x = _as_matrix(x, "X", len(self.feature_names))
        dtype = np.asarray(self.ensemble.thresholds).dtype
        with enable_x64(dtype == np.float64):
            return np.asarray(logits(self.ensemble, jnp.asarray(x, dtype))[:, 0])

    def __str__(self) -> str:
        return "\n".join(format_rule(r, self.feature_names) for r in ensemble_rules(self.ensemble, 0))


def _as_matrix(x, name: str, num_features: int | None = None) -> np.ndarray:
    x = np.asarray(x)
    if x.ndim != 2 or x.shape[0] < 1 or x.shape[1] < 1:
        raise ValueError(f"{name}: expected a non-empty 2-D array [n, d], got shape {x.shape}")
    if not np.issubdtype(x.dtype, np.number) or not np.all(np.isfinite(x)):
        raise ValueError(f"{name}: must contain only finite numbers (found NaN, inf or non-numbers)")
    if num_features is not None and x.shape[1] != num_features:
        raise ValueError(f"{name}: expected {num_features} features, got {x.shape[1]}")
    return x


def fit_rule_ensemble(
    X,
    y,
    num_rules: int = 12,
    loss: str = "squared",
    reg: float = 1.0,
    search: str = "greedy",
    beam_width: int = 4,
    max_conditions: int = 3,
    thresholds: str | int = "qcut",
    eps: float = 1e-4,
    newton_steps: int = 25,
    feature_names: Sequence[str] | None = None,
    precision: str = "float64",
) -> RuleModel:
    """Fit ``num_rules`` rules by orthogonal gradient boosting, refitting all weights after each.

    X [n, d]; y [n] (real for ``loss="squared"``, in {-1, +1} for ``"logistic"``); the objective
    is ``sum_i l(y_i, s_i) + (reg/2)||w||^2``. ``search`` is "greedy" or "beam" (``beam_width``
    conjunctions per depth); ``thresholds`` is "qcut" (the OGB reference code's propositions) or
    a number of quantile thresholds per feature; ``precision`` "float64" (default, matches the
    reference package) or "float32".
    """
    x = _as_matrix(X, "X")
    y = np.asarray(y)
    if y.ndim != 1 or y.shape[0] != x.shape[0]:
        raise ValueError(f"y: expected shape ({x.shape[0]},) to match X, got {y.shape}")
    if not np.issubdtype(y.dtype, np.number) or not np.all(np.isfinite(y)):
        raise ValueError("y: must contain only finite numbers")
    for name, value in (("num_rules", num_rules), ("max_conditions", max_conditions), ("beam_width", beam_width),
                        ("newton_steps", newton_steps)):
        check_int(name, value, 1)
    check_choice("loss", loss, sorted(LOSSES))
    if loss == "logistic" and not np.all(np.isin(y, (-1, 1))):
        raise ValueError("y: logistic loss needs labels in {-1, +1}")
    check_choice("search", search, list(ogb.SEARCHES))
    check_float("reg", reg, 0.0, math.inf)
    check_float("eps", eps, 0.0, math.inf, low_open=True)
    if thresholds != "qcut":
        if isinstance(thresholds, str):
            raise ValueError(f"thresholds: expected 'qcut' or an integer >= 1, got {thresholds!r}")
        check_int("thresholds", thresholds, 1)
    check_choice("precision", precision, ("float64", "float32"))
    if feature_names is None:
        feature_names = tuple(f"x{j}" for j in range(x.shape[1]))
    elif len(feature_names) != x.shape[1]:
        raise ValueError(f"feature_names: expected {x.shape[1]} names, got {len(feature_names)}")

    fit = _jitted_fit(int(num_rules), loss, float(reg), search, int(beam_width), int(max_conditions),
                      thresholds if thresholds == "qcut" else int(thresholds), float(eps), int(newton_steps))
    with enable_x64(precision == "float64"):
        dtype = jnp.float64 if precision == "float64" else jnp.float32
        ensemble, risk = fit(jnp.asarray(x, dtype), jnp.asarray(y, dtype))
        ensemble = jax.device_get(ensemble)
        risk = np.asarray(risk)
    return RuleModel(ensemble, risk, loss, tuple(feature_names))
