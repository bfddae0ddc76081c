"""Hyperparameter sweep: a grid of shape-preserving settings x seeds, vmapped and sharded over
devices (and hosts) in one compiled batch; one summary row per grid point.

    python benchmarks/sweep.py --grid grid.toml --out runs/sweep [--devices D]

``grid.toml``::

    env = "CartPole-v1"      # optional, default CartPole-v1
    seeds = 4                # seeds per grid point (PRNG streams as nsac train --seed S0)
    seed = 0                 # base seed S0
    eval_episodes = 20       # greedy episodes per seed at the end (0: none)
    [config]                 # fixed settings (anything NSACConfig accepts, shapes included)
    total_steps = 20000
    [grid]                   # lists of values; the sweep is their Cartesian product
    critic_lr = [1e-3, 2.5e-3]
    kl_coef = [1.0, 5.0]

Sweepable: gamma, gae_lambda, critic_lr, actor_reg, kl_coef, entropy_coef, ogb_eps,
warm_start_lr. Writes ``OUT/sweep.csv`` and ``OUT/sweep.json`` (rows + run facts) and
``OUT/sweep_curves.csv`` (point, seed, update, return_mean). Multi-host: set
``NSAC_COORDINATOR``/``NSAC_NUM_PROCESSES``/``NSAC_PROCESS_ID`` in every process (see README,
"Scaling"); process 0 writes the files. Without ``--grid`` a small CartPole demo grid runs.
"""

from __future__ import annotations

import argparse
import csv
import io
import sys
from pathlib import Path

DEMO = {"env": "CartPole-v1", "seeds": 2, "seed": 0, "eval_episodes": 10,
        "config": {"total_steps": 8 * 32 * 10, "num_envs": 8, "rollout_steps": 32, "num_rules": 4, "max_conditions": 2},
        "grid": {"critic_lr": [1e-3, 2.5e-3], "kl_coef": [1.0, 5.0]}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--grid", help="TOML grid file (default: a small CartPole demo grid)")
    p.add_argument("--out", default="runs/sweep", help="output folder (default runs/sweep)")
    p.add_argument("--devices", type=int, default=None, help="local devices per process (default: all)")
    args = p.parse_args(argv)

    from nsac_jax.running import sharding

    distributed = sharding.initialize_distributed()
    import jax

    from nsac_jax.learning.config import NSACConfig
    from nsac_jax.running.sweep import run_sweep
    from nsac_jax.util.errors import UsageError
    from nsac_jax.util.files import write_json_atomic, write_text_atomic
    from nsac_jax.util.seeds import check_seed
    from nsac_jax.util.tomlfile import read_toml

    try:
        spec = read_toml(args.grid, "--grid") if args.grid else DEMO
        unknown = set(spec) - {"env", "seeds", "seed", "eval_episodes", "config", "grid", "algo"}
        if unknown:
            raise UsageError(f"--grid: unknown keys {sorted(unknown)}")
        try:
            config = NSACConfig.from_dict({"env": spec.get("env", "CartPole-v1"), **spec.get("config", {})}).validate()
        except ValueError as e:
            raise UsageError(f"--grid [config]: {e}") from None
        try:
            base_seed = check_seed(spec.get("seed", 0))
        except ValueError as e:
            raise UsageError(f"--grid: {e}") from None
        result = run_sweep(config, spec.get("grid", {}), int(spec.get("seeds", 1)), base_seed,
                           int(spec.get("eval_episodes", 20)), args.devices, spec.get("algo", "nsac"),
                           log=lambda m: print(m, file=sys.stderr, flush=True))
    except UsageError as e:
        print(f"sweep: {e}", file=sys.stderr)
        return 2
    if distributed and jax.process_index() != 0:
        return 0
    out = Path(args.out)
    curves = result.pop("curves")
    rows = result["rows"]
    write_json_atomic(out / "sweep.json", result)
    buf = io.StringIO()
    cols = [k for k in rows[0] if k != "final_return_per_seed"]
    w = csv.writer(buf)
    w.writerow(cols)
    for r in rows:
        w.writerow(["" if r[c] is None else r[c] for c in cols])
    write_text_atomic(out / "sweep.csv", buf.getvalue())
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["point", "seed", "update", "return_mean"])
    for run in range(curves.shape[0]):
        for u in range(curves.shape[1]):
            w.writerow([run // result["seeds"], run % result["seeds"], u + 1, f"{curves[run, u]:.6g}"])
    write_text_atomic(out / "sweep_curves.csv", buf.getvalue())
    for r in rows:
        hp = ", ".join(f"{k}={r[k]:g}" for k in result["grid"])
        fr = "n/a" if r["final_return_mean"] is None else f"{r['final_return_mean']:.2f} +- {r['final_return_std']:.2f}"
        print(f"point {r['point']:3d}  {hp}  final return {fr}")
    print(f"wrote {out}/sweep.csv, sweep.json, sweep_curves.csv", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
