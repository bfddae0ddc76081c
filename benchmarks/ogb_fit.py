"""Supervised OGB: ``fit_rule_ensemble`` against the OGB authors' package fastogb.

Same data (``benchmarks/fastogb_cases.make_data``), same settings on both sides: 12 rules, greedy
search, reg 1, epsilon 1e-4, the qcut propositions, float64, and no practical depth limit
(fastogb's greedy search has none; ours gets ``--max-conditions 16``).

1. Single fits, n = 2,000 / 5,000 / 10,000, d = 6, squared and logistic loss: fit time after
   compilation (median of ``--repeats``; fastogb after a warm-up fit that compiles its numba
   kernels), compile time, the max relative difference of the two risk paths, and where they
   part the rule and both sides' objective there (``fastogb_cases.parting_rule``: a tie when the
   relative gap is at rounding level).
2. A batch of ``--batch`` independent fits (data seeds 0..B-1, n = ``--batch-n``, d = 6):
   ``jax.jit(jax.vmap(make_fit(...)))`` in float64 against fastogb run B times in a row.

Targets: the risk paths equal where they meet no tie (issue 19; issue 2 asked them equal
everywhere); single fit no slower than fastogb (at n = 2,000, 10,000 and 100,000 in issue 19);
the batch >= 2x (issue 19) and >= 4x (issue 2) faster than fastogb run B times. Prints a table
and writes ``benchmarks/results/ogb_fit.json``.

    .venv/bin/python benchmarks/ogb_fit.py [--sizes 2000 5000 10000 100000] [--batch 32] [--batch-n 2000]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

import nsac_jax
from benchmarks.fastogb_cases import fastogb_fit, make_data, parting_rule, tie
from nsac_jax.core.supervised import make_fit
from nsac_jax.util.compat import enable_x64

ROOT = pathlib.Path(__file__).resolve().parent.parent

RESULTS = ROOT / "benchmarks" / "results" / "ogb_fit.json"
NUM_RULES, REG, D = 12, 1.0, 6


def timed(fn, repeats: int) -> tuple[float, object]:
    """Median wall time of ``repeats`` calls and the last result."""
    times, out = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), out


def rel_diff(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b) / np.abs(b)))


def single_fit(n: int, loss: str, seed: int, max_conditions: int, repeats: int) -> dict:
    x, y_sq, y_log = make_data(n, D, seed)
    y = y_sq if loss == "squared" else y_log

    def ours():
        return nsac_jax.fit_rule_ensemble(x, y, num_rules=NUM_RULES, loss=loss, reg=REG,
                                          max_conditions=max_conditions)

    start = time.perf_counter()
    ours()  # compiles (cached per setting and shape) and runs once
    first = time.perf_counter() - start
    ours_s, model = timed(ours, repeats)
    fastogb_fit(x, y, loss, NUM_RULES, REG)  # warm-up: numba kernels
    ref_s, ref = timed(lambda: fastogb_fit(x, y, loss, NUM_RULES, REG), repeats)
    ref_risk = np.asarray(ref.loss_history_)
    parting = parting_rule(jax.device_get(model.ensemble), ref, x, y, loss, REG)
    return {
        "n": n, "d": D, "loss": loss, "seed": seed,
        "ours_seconds": ours_s, "ours_compile_seconds": max(first - ours_s, 0.0),
        "fastogb_seconds": ref_s, "speedup": ref_s / ours_s,
        "risk_max_rel_diff": rel_diff(model.risk_path, ref_risk), "parting": parting,
        "ours_risk_path": model.risk_path.tolist(), "fastogb_risk_path": ref_risk.tolist(),
    }


def batch_fit(n: int, loss: str, batch: int, max_conditions: int, repeats: int) -> dict:
    data = [make_data(n, D, seed) for seed in range(batch)]
    xs = np.stack([x for x, _, _ in data])
    ys = np.stack([(ysq if loss == "squared" else ylog) for _, ysq, ylog in data])
    fit = jax.jit(jax.vmap(make_fit(NUM_RULES, loss, REG, "greedy", 4, max_conditions, "qcut", 1e-4, 25)))
    with enable_x64(True):
        xj, yj = jnp.asarray(xs), jnp.asarray(ys)
        start = time.perf_counter()
        compiled = fit.lower(xj, yj).compile()
        compile_s = time.perf_counter() - start
        ours_s, (ensembles, risk) = timed(lambda: jax.block_until_ready(compiled(xj, yj)), repeats)
        ensembles, risk = jax.device_get(ensembles), np.asarray(risk)
    fastogb_fit(xs[0], ys[0], loss, NUM_RULES, REG)  # warm-up
    start = time.perf_counter()
    models = [fastogb_fit(xs[i], ys[i], loss, NUM_RULES, REG) for i in range(batch)]
    ref_s = time.perf_counter() - start
    refs = [np.asarray(m.loss_history_) for m in models]
    diffs = [rel_diff(risk[i], refs[i]) for i in range(batch)]
    partings = [parting_rule(jax.tree.map(lambda leaf, i=i: leaf[i], ensembles), models[i], xs[i], ys[i], loss, REG)
                for i in range(batch)]
    at_tie = [p for p in partings if tie(p)]
    return {
        "n": n, "d": D, "loss": loss, "batch": batch,
        "ours_seconds": ours_s, "ours_compile_seconds": compile_s, "fastogb_seconds": ref_s,
        "speedup": ref_s / ours_s,
        "fits_within_1e-6": int(sum(v < 1e-6 for v in diffs)),
        "fits_on_fastogb_path": sum(p is None for p in partings), "fits_parting_at_a_tie": len(at_tie),
        "fits_parting_otherwise": sum(p is not None for p in partings) - len(at_tie),
        "risk_max_rel_diff_median": float(np.median(diffs)), "risk_max_rel_diff_max": float(np.max(diffs)),
        "final_risk_mean_ours": float(np.mean(risk[:, -1])),
        "final_risk_mean_fastogb": float(np.mean([r[-1] for r in refs])),
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[2000, 5000, 10000], help="n of the single fits")
    parser.add_argument("--losses", nargs="+", default=["squared", "logistic"], choices=["squared", "logistic"])
    parser.add_argument("--seed", type=int, default=0, help="data seed of the single fits (default 0)")
    parser.add_argument("--max-conditions", type=int, default=16, help="our depth limit (default 16)")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per single fit (median; default 3)")
    parser.add_argument("--batch", type=int, default=32, help="independent fits in the vmapped batch (default 32)")
    parser.add_argument("--batch-n", type=int, default=2000, help="n of each batched fit (default 2000)")
    parser.add_argument("--batch-repeats", type=int, default=1, help="timed runs of the batch (median; default 1)")
    parser.add_argument("--out", type=pathlib.Path, default=RESULTS, help=f"JSON output (default {RESULTS})")
    args = parser.parse_args(argv)

    import fastogb  # noqa: F401  (fail early with a clear error when it is missing)

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    singles, batches = [], []
    print(f"{'n':>6} {'loss':>9} {'ours s':>8} {'compile s':>9} {'fastogb s':>9} {'speedup':>8} {'risk rel diff':>13} "
          "paths")
    for n in args.sizes:
        for loss in args.losses:
            r = single_fit(n, loss, args.seed, args.max_conditions, args.repeats)
            singles.append(r)
            print(f"{n:>6} {loss:>9} {r['ours_seconds']:>8.3f} {r['ours_compile_seconds']:>9.2f} "
                  f"{r['fastogb_seconds']:>9.3f} {r['speedup']:>7.2f}x {r['risk_max_rel_diff']:>13.2e} "
                  f"{_paths(r['parting'])}", flush=True)
    print(f"\n{'batch':>6} {'n':>6} {'loss':>9} {'ours s':>8} {'compile s':>9} {'fastogb s':>9} {'speedup':>8} "
          "same path / part at a tie / otherwise")
    for loss in args.losses:
        r = batch_fit(args.batch_n, loss, args.batch, args.max_conditions, args.batch_repeats)
        batches.append(r)
        print(f"{r['batch']:>6} {r['n']:>6} {loss:>9} {r['ours_seconds']:>8.3f} {r['ours_compile_seconds']:>9.2f} "
              f"{r['fastogb_seconds']:>9.3f} {r['speedup']:>7.2f}x {r['fits_on_fastogb_path']:>4} / "
              f"{r['fits_parting_at_a_tie']} / {r['fits_parting_otherwise']}", flush=True)

    record = {
        "benchmark": "ogb_fit",
        "settings": {"num_rules": NUM_RULES, "reg": REG, "d": D, "search": "greedy", "epsilon": 1e-4,
                     "thresholds": "qcut", "max_conditions": args.max_conditions, "precision": "float64",
                     "newton_steps": 25, "repeats": args.repeats, "batch_repeats": args.batch_repeats},
        "single": singles, "batch": batches,
        "targets": {
            "equal_risk (max rel diff < 1e-6)": all(r["risk_max_rel_diff"] < 1e-6 for r in singles),
            "equal_path_where_no_tie": all(r["parting"] is None or tie(r["parting"]) for r in singles)
            and all(r["fits_parting_otherwise"] == 0 for r in batches),
            "single_fit_no_slower": all(r["speedup"] >= 1.0 for r in singles),
            "batch_2x_faster": all(r["speedup"] >= 2.0 for r in batches),
            "batch_4x_faster": all(r["speedup"] >= 4.0 for r in batches),
        },
        "machine": {"platform": platform.platform(), "processor": platform.processor(),
                    "cpu_count": os.cpu_count(), "load_average_at_start": load,
                    "jax_version": jax.__version__, "devices": [str(dv) for dv in jax.devices()],
                    "fastogb_version": _version("fastogb"), "python": platform.python_version()},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=2) + "\n")
    print(f"\ntargets: {record['targets']}\nwrote {args.out}")


def _paths(parting: dict | None) -> str:
    if parting is None:
        return "same"
    return (f"part at rule {parting['rule'] + 1} (objective gap {parting['relative_gap']:.1e}; searches part at "
            f"condition {parting['search_depth'] + 1}, gap {parting['step_gap']:.1e}): "
            f"{'a tie' if tie(parting) else 'NOT a tie'}")


def _version(name: str) -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(name)
    except PackageNotFoundError:
        return None


if __name__ == "__main__":
    main()
