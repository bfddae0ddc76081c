"""How far above the rule-based controller can a fixed controller get? (issue: HVAC)

The HVAC targets ask NSAC to beat the seasonal rule-based controller (RBC,
:func:`envs.hvac.rule_based_controller`). This measures how much room there is above it within
simple controller classes, so that a learned policy's gap can be told apart from a gap that no
such policy could close.

A *table controller* acts ``table[month - 1, bin]``, ``table`` an int array ``[12, B]`` of actions
and ``bin`` the interval of one more feature among ``B - 1`` edges (no feature: ``B = 1``). Classes
(``CLASSES``): by month; by month and 6-hour block of the day; by month and outdoor temperature
(edges 5, 12, 18, 24, 30 degC). Each class's search starts at the RBC's table and does coordinate
ascent: for every cell in turn it tries all 10 actions with the rest fixed and keeps the best where
that raises the mean return over ``--episodes`` one-year episodes (training keys), for up to
``--sweeps`` sweeps or until a sweep changes nothing. The found table is then scored on as many
held-out keys. ``--real`` also runs, in real EnergyPlus (``sinergym:Eplus-5zone-hot-discrete-v1``,
one simulated year each, ~1 min), the RBC and every one-month deviation of it by one action index
up or down for that month only (``hvac.ACTION_NAMES``: from action 8 that moves the heating setpoint
by 1 degC, from action 4 heating and cooling by 1 degC each), and then the RBC with every month set
as its best deviation where that one beat the RBC (:func:`combine_improvements`).

The surrogates' one-year episodes here are :func:`benchmarks.hvac.surrogate_year`'s (reset and step
keys from one key), other weather years than the evaluation episodes of Table 1 and
``robustness.py`` (``nsac_jax.learning.evaluate``): the RBC's figures differ from theirs by that
weather, and the gain is measured between controllers on the same keys.

    .venv/bin/python benchmarks/hvac_headroom.py [--envs HVAC-1Zone-v0 HVAC-5Zone-v0] [--episodes 4] [--sweeps 3]
        [--real]

Writes ``benchmarks/results/hvac_headroom.json`` (a resumable store: a search or a real year
already there with the same settings and code is not rerun) and ``hvac_headroom.md``.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import envs
from benchmarks.bench_common import RESULTS, OneLineParser, Store, add_any_code_flag
from benchmarks.hvac import RealYears, surrogate_year
from envs import hvac, sinergym_setup
from nsac_jax.util.files import write_text_atomic

ENVS = ("HVAC-1Zone-v0", "HVAC-5Zone-v0")
NUM_ACTIONS = len(hvac.HEATING_SETPOINTS)
CLASSES: dict[str, tuple[str | None, tuple[float, ...]]] = {
    "month": (None, ()),
    "month x 6-hour block": ("hour", (6.0, 12.0, 18.0)),
    "month x outdoor temperature": ("outdoor_temperature", (5.0, 12.0, 18.0, 24.0, 30.0)),
}
TRAIN_SEED, TEST_SEED = 123, 999


def rbc_table(bins: int) -> np.ndarray:
    """The RBC as a table controller (its action for each month, whatever the bin). -> int [12, bins]"""
    months = jnp.arange(1, 13, dtype=jnp.float32)[:, None]
    by_month = np.asarray(hvac.rule_based_controller(months, ("month",)), np.int32)
    return np.repeat(by_month[:, None], bins, axis=1)


def table_controller(table: jax.Array, names: tuple[str, ...], feature: str | None, edges: tuple[float, ...]):
    """``obs [D] -> table[month - 1, bin]``: ``bin`` counts the ``edges`` at or below ``feature`` (0 without
    a feature). ``table`` int ``[12, len(edges) + 1]``."""
    month = names.index("month")
    column = None if feature is None else names.index(feature)
    edge_values = jnp.asarray(edges, jnp.float32)

    def act(obs):
        row = obs[month].astype(jnp.int32) - 1
        col = 0 if column is None else jnp.searchsorted(edge_values, obs[column], side="right")
        return table[row, col]

    return act


def table_returns(env_id: str, feature: str | None, edges: tuple[float, ...]):
    """``returns(tables int [N, 12, B], keys [K]) -> [N, K]``: each table's yearly return for each key
    in the surrogate ``env_id`` (jitted, vmapped over tables and keys)."""
    env, params = envs.make(env_id)
    names = envs.spec(env_id).feature_names

    def one(table, key):
        return surrogate_year(env, params, table_controller(table, names, feature, edges), key)

    return jax.jit(jax.vmap(lambda t, keys: jax.vmap(lambda k: one(t, k))(keys), in_axes=(0, None)))


class Ascent(NamedTuple):
    table: np.ndarray  # int [12, B], the found table
    score: float  # its score
    start_score: float  # the start table's score
    changes: list[int]  # cells changed per sweep


def coordinate_ascent(score, start: np.ndarray, keys: jax.Array, sweeps: int) -> Ascent:
    """Coordinate ascent from ``start`` (int ``[12, B]``) on ``score(tables [N, 12, B], keys) -> [N]``:
    each cell in turn takes the action of the highest score (all ``NUM_ACTIONS`` tried in one call,
    the rest fixed) where that is strictly above the cell's current action's score in the same call
    (a tie keeps the current action); stops after ``sweeps`` sweeps or one without a change."""
    table = start.copy()
    best, start_score, changes = -np.inf, None, []
    for _ in range(sweeps):
        changed = 0
        for cell in np.ndindex(table.shape):
            candidates = np.repeat(table[None], NUM_ACTIONS, axis=0)
            candidates[(slice(None), *cell)] = np.arange(NUM_ACTIONS)
            scores = np.asarray(score(jnp.asarray(candidates), keys))
            action = int(np.argmax(scores))
            best = float(scores[table[cell]])
            start_score = best if start_score is None else start_score
            if scores[action] > best:
                table[cell], best = action, float(scores[action])
                changed += 1
        changes.append(changed)
        if not changed:
            break
    return Ascent(table, best, start_score, changes)


def surrogate_search(env_id: str, name: str, episodes: int, sweeps: int) -> dict:
    """Coordinate ascent over class ``name``'s tables in ``env_id`` from the RBC's table on
    ``episodes`` training keys, then the RBC and the found table on as many held-out keys. The record:
    ``rbc_train``/``found_train`` (mean return on the training keys), ``rbc_test``/``found_test`` (held
    out), ``test_gains`` (found minus RBC per held-out key), ``cells``, ``cells_changed``,
    ``changes_per_sweep``, ``table`` and ``seconds``."""
    feature, edges = CLASSES[name]
    returns = table_returns(env_id, feature, edges)
    train = jax.random.split(jax.random.key(TRAIN_SEED), episodes)
    test = jax.random.split(jax.random.key(TEST_SEED), episodes)
    start = time.perf_counter()
    rbc = rbc_table(len(edges) + 1)
    table, best, rbc_train, changes = coordinate_ascent(lambda t, k: returns(t, k).mean(axis=1), rbc, train, sweeps)
    test_scores = np.asarray(returns(jnp.asarray(np.stack([rbc, table])), test))
    return {"rbc_train": rbc_train, "found_train": best,
            "rbc_test": float(test_scores[0].mean()), "found_test": float(test_scores[1].mean()),
            "test_gains": (test_scores[1] - test_scores[0]).tolist(),
            "cells": int(table.size), "cells_changed": int((table != rbc).sum()), "changes_per_sweep": changes,
            "table": table.tolist(), "seconds": time.perf_counter() - start}


def month_deviations() -> list[tuple[str, np.ndarray]]:
    """The RBC's month table and each of its one-month, one-action deviations: [(label, int [12])]."""
    rbc = rbc_table(1)[:, 0]
    out = [("RBC", rbc)]
    for month in range(12):
        for step in (-1, 1):
            action = int(rbc[month]) + step
            if 0 <= action < NUM_ACTIONS:
                table = rbc.copy()
                table[month] = action
                out.append((f"month {month + 1}: action {action} ({hvac.ACTION_NAMES[action]})", table))
    return out


def combine_improvements(tables: list[np.ndarray], returns: list[float]) -> np.ndarray:
    """The first table (the RBC's, int ``[12]``) with each month set as in the highest-returning of
    the other ``tables`` that differ from it in that month and return more than it; unchanged where
    none does. -> int [12]"""
    base, combined, best = tables[0], tables[0].copy(), np.full(12, returns[0])
    for table, total in zip(tables[1:], returns[1:]):
        for month in np.flatnonzero(table != base):
            if total > best[month]:
                combined[month], best[month] = table[month], total
    return combined


def month_table_policy(obs: jax.Array, names: tuple[str, ...], table: jax.Array) -> jax.Array:
    """:class:`benchmarks.hvac.RealYears`'s policy form of the month table ``table`` (int ``[12, 1]``)."""
    return table_controller(table, names, None, ())(obs)


def real_cell(store: Store, label: str, table: np.ndarray, real_years: RealYears) -> float:
    """The yearly return in real EnergyPlus of the month table ``table`` (int ``[12]``): from the
    store, else one simulated year of ``real_years`` (a :class:`RealYears` of
    :func:`month_table_policy`), then stored."""
    key, settings = f"real|{label}", {"table": table.tolist()}
    cell = store.get(key, settings)
    if cell is None:
        start = time.perf_counter()
        total, _ = real_years(jnp.asarray(table[:, None], jnp.int32))
        cell = {"return": total, "seconds": time.perf_counter() - start}
        store.put(key, settings, cell)
        print(f"[{key}] {total:,.1f}", flush=True)
    return cell["return"]


def markdown(store: Store) -> str:
    """The report: one row per surrogate search, then the real-EnergyPlus years sorted by return."""
    cells = store.data["cells"]
    lines = ["# Headroom above the rule-based controller", "",
             "Generated by `benchmarks/hvac_headroom.py` (its docstring gives the method). Surrogates: "
             "coordinate ascent over table controllers from the RBC's table, scored on training keys, then "
             "on as many held-out keys.", "",
             "| env | class | cells | changed | RBC (train) | found (train) | RBC (held out) | found (held out) "
             "| gain held out | smallest gain of a held-out key |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for key, c in sorted(cells.items()):
        if key.startswith("surrogate|"):
            _, env_id, name = key.split("|")
            gain = c["found_test"] - c["rbc_test"]
            lines.append(f"| {env_id} | {name} | {c['cells']} | {c['cells_changed']} | {c['rbc_train']:,.1f} | "
                         f"{c['found_train']:,.1f} | {c['rbc_test']:,.1f} | {c['found_test']:,.1f} | "
                         f"{gain:+,.1f} ({100 * gain / abs(c['rbc_test']):+.3f}%) | {min(c['test_gains']):+,.1f} |")
    real = [(key.split("|", 1)[1], c) for key, c in cells.items() if key.startswith("real|")]
    if real:
        base = next((c["return"] for label, c in real if label == "RBC"), None)
        lines += ["", "## Real EnergyPlus: the RBC and its one-month deviations", "",
                  "`sinergym:Eplus-5zone-hot-discrete-v1`, one simulated year each (deterministic weather). Wall "
                  "seconds include the worker's start and compilation for the first year a run computes.", "",
                  "| controller | yearly return | vs RBC | wall s |", "| --- | --- | --- | --- |"]
        for label, c in sorted(real, key=lambda lc: -lc[1]["return"]):
            diff = "" if base is None else f"{c['return'] - base:+,.1f}"
            lines.append(f"| {label} | {c['return']:,.1f} | {diff} | {c['seconds']:.0f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    """The searches of ``--envs`` not yet in the store, the real years with ``--real``, then the report."""
    parser = OneLineParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", nargs="+", choices=ENVS, default=list(ENVS))
    parser.add_argument("--episodes", type=int, default=4,
                        help="one-year episodes per score, training and held out (4)")
    parser.add_argument("--sweeps", type=int, default=3, help="coordinate-ascent sweeps at most (3)")
    parser.add_argument("--real", action="store_true", help="also the RBC's one-month deviations in real EnergyPlus")
    parser.add_argument("--report-only", action="store_true", help="rewrite the markdown, run nothing")
    add_any_code_flag(parser)
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.sweeps < 1:
        parser.error("--episodes and --sweeps: expected at least 1")
    if args.real and not args.report_only:
        try:  # before any search: real EnergyPlus needs the worker environment
            sinergym_setup.worker_python()
        except sinergym_setup.SinergymSetupError as e:
            parser.error(f"--real: {e}")
    store = Store(RESULTS / "hvac_headroom.json", args.any_code)
    for env_id in [] if args.report_only else args.envs:
        for name in CLASSES:
            key = f"surrogate|{env_id}|{name}"
            settings = {"episodes": args.episodes, "sweeps": args.sweeps, "class": list(map(str, CLASSES[name])),
                        "keys": [TRAIN_SEED, TEST_SEED]}
            if store.get(key, settings):
                continue
            record = surrogate_search(env_id, name, args.episodes, args.sweeps)
            store.put(key, settings, record)
            print(f"[{key}] RBC {record['rbc_test']:,.1f} found {record['found_test']:,.1f} held out "
                  f"({record['cells_changed']} of {record['cells']} cells changed, {record['seconds']:.0f} s)",
                  flush=True)
    if args.real and not args.report_only:
        deviations = month_deviations()
        with RealYears(month_table_policy) as real_years:
            returns = [real_cell(store, label, table, real_years) for label, table in deviations]
            combined = combine_improvements([t for _, t in deviations], returns)
            months = ", ".join(str(m + 1) for m in np.flatnonzero(combined != deviations[0][1]))
            if months:
                real_cell(store, f"RBC with every improving deviation (months {months})", combined, real_years)
    write_text_atomic(RESULTS / "hvac_headroom.md", markdown(store))
    print(markdown(store))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
