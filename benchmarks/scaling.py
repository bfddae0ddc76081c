"""Seed scaling over (forced) host devices: wall time of 1, 8, 32 and 128 CartPole seeds sharded
over 1, 2 and 4 devices (``nsac_jax.running.sharding``; 1 seed splits its 8 envs over the devices), env
steps/s overall and per CPU core.

    python benchmarks/scaling.py [--seeds 1 8 32 128] [--devices 1 2 4] [--updates 6] [--out benchmarks/results/scaling.json]

Each device count runs in its own subprocess with
``XLA_FLAGS=--xla_force_host_platform_device_count=D`` (forced host devices share the machine's
cores: they measure partitioning overhead and per-device batch effects, not extra hardware).
``train_seconds`` excludes compilation (reported apart); the small budget keeps the whole
benchmark under ~10 minutes on a 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONFIG = dict(num_envs=8, rollout_steps=32, total_steps=8 * 32 * 6, num_rules=4, max_conditions=2)

CHILD = r"""
import json, sys, time, jax
from nsac_jax.running import sharding
from nsac_jax.learning.config import NSACConfig
from nsac_jax.learning.nsac import make_trainer
from nsac_jax.running.runner import seed_keys
config = NSACConfig(env="CartPole-v1", **json.loads(sys.argv[1]))
tr = make_trainer(config)
for n in json.loads(sys.argv[2]):
    plan = sharding.plan_seeds(n, len(jax.local_devices()), num_envs=config.num_envs)
    t0 = time.perf_counter()
    keys = plan.put(seed_keys(0, n))
    init = plan.compile(tr.init, keys)
    state = init(keys)
    run = plan.compile(lambda s: tr.run(s, config.num_updates, None, 0), state)
    compile_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    state, metrics = run(state)
    jax.block_until_ready(metrics)
    train_s = time.perf_counter() - t1
    print(json.dumps({"seeds": n, "devices": plan.num_devices, "env_devices": plan.env_devices, "per_device": plan.per_device,
                      "compile_seconds": compile_s, "train_seconds": train_s,
                      "env_steps": n * config.num_updates * config.steps_per_update}), flush=True)
"""


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 8, 32, 128])
    p.add_argument("--devices", type=int, nargs="+", default=[1, 2, 4])
    p.add_argument("--updates", type=int, default=6, help="updates of 8 envs x 32 steps per seed (default 6)")
    p.add_argument("--out", default=str(ROOT / "benchmarks/results/scaling.json"))
    args = p.parse_args(argv)
    cores = os.cpu_count() or 1
    rows, t_all = [], time.perf_counter()
    config = {**CONFIG, "total_steps": CONFIG["num_envs"] * CONFIG["rollout_steps"] * args.updates}
    for d in args.devices:
        env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={d}", "JAX_PLATFORMS": "cpu"}
        proc = subprocess.run([sys.executable, "-c", CHILD, json.dumps(config), json.dumps(args.seeds)], cwd=ROOT,
                              env=env, capture_output=True, text=True, timeout=900)
        if proc.returncode != 0:
            print(proc.stderr[-3000:], file=sys.stderr)
            return 1
        for line in proc.stdout.splitlines():
            r = json.loads(line)
            r["env_steps_per_second"] = r["env_steps"] / r["train_seconds"]
            r["env_steps_per_second_per_core"] = r["env_steps_per_second"] / cores
            rows.append(r)
            print(f"devices {d}  seeds {r['seeds']:4d}  compile {r['compile_seconds']:6.1f} s  train {r['train_seconds']:7.2f} s"
                  f"  {r['env_steps_per_second']:9.0f} env steps/s  ({r['env_steps_per_second_per_core']:8.0f} per core)", flush=True)
    import jax

    result = {"env": "CartPole-v1", "config": config, "cpu_cores": cores, "jax_version": jax.__version__,
              "platform": "cpu (forced host devices)", "benchmark_seconds": time.perf_counter() - t_all, "rows": rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
