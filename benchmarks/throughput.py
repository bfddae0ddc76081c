"""Training throughput of NSAC against a plain neural PPO in one harness, on CartPole-v1.

Both learners run through ``nsac_jax.running.runner.run_training`` (vmapped seeds, compiled chunks,
compile time excluded) with the same rollout shape (E envs x S steps per update) at each seed
count (``--seeds``, default 1, 8 and 32), in ``--rounds`` rounds over all of them, the fastest
round kept per learner and seed count (two single runs on this 2-core machine gave PPO at 8
seeds 318k and 153k env steps/s); PPO uses 64x64 tanh MLPs for actor and critic and
purejaxrl's fast schedule, 4 epochs of 4 minibatches (256 of the 1,024 samples); NSAC also with
``search_every`` = ``--search-every`` (a rule searched on every N-th update once the ensembles
are full, the refit alone between), learner "nsac_search_every". Also: the
8-seed vs 1-seed wall time, peak memory (RSS) of an 8-seed NSAC run in a fresh process, and
jitted batch inference of a 12-rule policy against the MLP actor on 100,000 states. Targets
(issue 19): NSAC >= PPO env steps/s at every seed count; 8-seed peak memory < 2 GiB. Writes
benchmarks/results/throughput.json. Time it on a quiet machine: the load average at the end is
recorded with the figures.

    python benchmarks/throughput.py [--total-steps 131072] [--seeds 1 8 32] [--rounds 3] [--search-every 4]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.bench_common import OneLineParser
from nsac_jax.baselines.ppo import PPOConfig
from nsac_jax.core.rules import RuleEnsemble, logits
from nsac_jax.learning.config import NSACConfig
from nsac_jax.learning.networks import MLP
from nsac_jax.running.runner import run_training
from nsac_jax.util.files import write_json_atomic

RESULTS = Path(__file__).parent / "results"
E, S = 8, 128

PEAK_MEMORY_SNIPPET = """
import resource, sys
from nsac_jax.learning.config import NSACConfig
from nsac_jax.running.runner import run_training
run_training(NSACConfig(env="CartPole-v1", total_steps=int(sys.argv[1])), 8, 0, log=lambda m: None)
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)
"""


def timed_run(algo: str, config, seeds: int) -> dict:
    outcome = run_training(config, seeds, 0, log=lambda m: None, algo=algo)
    return {"algo": algo, "seeds": seeds, "train_seconds": outcome.train_seconds,
            "compile_seconds": outcome.compile_seconds, "env_steps_per_second": outcome.env_steps_per_second}


def inference_timing(num_states: int = 100_000, repeats: int = 20) -> dict:
    rng = np.random.default_rng(0)
    num_a, num_k, num_c, d = 2, 12, 3, 4
    ensemble = RuleEnsemble(
        features=jnp.asarray(rng.integers(0, d, (num_a, num_k, num_c)), jnp.int32),
        thresholds=jnp.asarray(rng.normal(size=(num_a, num_k, num_c)), jnp.float32),
        signs=jnp.asarray(rng.choice([-1.0, 1.0], (num_a, num_k, num_c)), jnp.float32),
        cond_mask=jnp.asarray(rng.random((num_a, num_k, num_c)) < 0.8),
        weights=jnp.asarray(rng.normal(size=(num_a, num_k)), jnp.float32),
        rule_mask=jnp.ones((num_a, num_k), bool),
    )
    x = jnp.asarray(rng.normal(size=(num_states, d)), jnp.float32)
    mlp = MLP((64, 64), out=num_a)
    params = mlp.init(jax.random.key(0), x[:1])
    rule_fn = jax.jit(lambda e, s: jnp.argmax(logits(e, s), -1))
    mlp_fn = jax.jit(lambda p, s: jnp.argmax(mlp.apply(p, s), -1))
    out = {}
    for name, fn, arg in (("rules_12_per_action", rule_fn, ensemble), ("mlp_64x64", mlp_fn, params)):
        fn(arg, x).block_until_ready()
        t = time.perf_counter()
        for _ in range(repeats):
            fn(arg, x).block_until_ready()
        out[name] = (time.perf_counter() - t) / repeats
    return {"states": num_states, "seconds_per_batch": out}


def main() -> None:
    parser = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--total-steps", type=int, default=131_072, help="env steps per seed for each timed run")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 8, 32], help="seed counts to time (1 and 8 always)")
    parser.add_argument("--rounds", type=int, default=3, help="rounds over every run, the fastest kept (default 3)")
    parser.add_argument("--search-every", type=int, default=4,
                        help="NSAC's search_every for its second timed config (default 4; 1 skips it)")
    args = parser.parse_args()
    if args.rounds < 1:
        parser.error(f"--rounds must be >= 1, got {args.rounds}")
    if args.search_every < 1:
        parser.error(f"--search-every must be >= 1, got {args.search_every}")
    steps = args.total_steps
    seed_counts = sorted({1, 8, *args.seeds})
    if seed_counts[0] < 1:
        parser.error(f"--seeds must be >= 1, got {seed_counts[0]}")
    nsac = NSACConfig(env="CartPole-v1", num_envs=E, rollout_steps=S, total_steps=steps)
    ppo = PPOConfig(env="CartPole-v1", num_envs=E, rollout_steps=S, total_steps=steps, minibatch_size=256, num_epochs=4)
    learners = [("nsac", "nsac", nsac), ("ppo", "ppo", ppo)]
    if args.search_every > 1:
        learners.append(("nsac_search_every", "nsac", dataclasses.replace(nsac, search_every=args.search_every)))
    all_runs = []
    for r in range(args.rounds):  # the learners back to back at each count, so all see the same machine
        for seeds in seed_counts:
            for name, algo, config in learners:
                all_runs.append({**timed_run(algo, config, seeds), "algo": name, "round": r,
                                 "load_average": os.getloadavg()[0]})
                print(f"round {r + 1}: {name} {seeds} seeds: {all_runs[-1]['env_steps_per_second']:.0f} env steps/s",
                      flush=True)
    best = {}
    for run in all_runs:  # per learner and seed count, the fastest round
        key = (run["algo"], run["seeds"])
        if key not in best or run["env_steps_per_second"] > best[key]["env_steps_per_second"]:
            best[key] = run
    runs = list(best.values())
    mem = subprocess.run([sys.executable, "-c", PEAK_MEMORY_SNIPPET, str(steps)], capture_output=True, text=True,
                         env={**os.environ}, timeout=1800)
    peak = int(mem.stdout.strip().splitlines()[-1]) if mem.returncode == 0 else None
    by = {(r["algo"], r["seeds"]): r for r in runs}
    result = {
        "env": "CartPole-v1", "num_envs": E, "rollout_steps": S, "env_steps_per_seed": steps,
        "runs": runs, "all_runs": all_runs,
        "ppo_schedule": {"num_epochs": ppo.num_epochs, "minibatch_size": ppo.minibatch_size},
        "nsac_vs_ppo_steps_per_second": {
            str(n): by["nsac", n]["env_steps_per_second"] / by["ppo", n]["env_steps_per_second"] for n in seed_counts},
        "search_every": args.search_every,
        "nsac_search_every_vs_ppo_steps_per_second": {
            str(n): by["nsac_search_every", n]["env_steps_per_second"] / by["ppo", n]["env_steps_per_second"]
            for n in seed_counts} if args.search_every > 1 else None,
        "nsac_8_vs_1_seed_wall_ratio": by["nsac", 8]["train_seconds"] / by["nsac", 1]["train_seconds"],
        "nsac_8_seed_peak_rss_bytes": peak,
        "inference": inference_timing(),
        "load_average_at_end": os.getloadavg(),
        "jax_version": jax.__version__,
    }
    write_json_atomic(RESULTS / "throughput.json", result)
    print(f"{'learner':17s} {'seeds':>5s} {'train s':>8s} {'env steps/s':>12s}")
    for r in runs:
        print(f"{r['algo']:17s} {r['seeds']:5d} {r['train_seconds']:8.1f} {r['env_steps_per_second']:12.0f}")
    ratios = ", ".join(f"{n} seeds {r:.2f}" for n, r in result["nsac_vs_ppo_steps_per_second"].items())
    print(f"NSAC/PPO steps/s: {ratios} (target >= 1 at each)")
    if args.search_every > 1:
        ratios = ", ".join(f"{n} seeds {r:.2f}" for n, r in result["nsac_search_every_vs_ppo_steps_per_second"].items())
        print(f"NSAC (search_every {args.search_every})/PPO steps/s: {ratios}")
    print(f"NSAC 8-seed / 1-seed wall time: {result['nsac_8_vs_1_seed_wall_ratio']:.2f}")
    print(f"NSAC 8-seed peak RSS: {peak / 2**30:.2f} GiB (target < 2)" if peak else f"peak memory run failed: {mem.stderr[-500:]}")
    inf = result["inference"]["seconds_per_batch"]
    print(f"inference on 100k states: rules {inf['rules_12_per_action'] * 1e3:.2f} ms, MLP {inf['mlp_64x64'] * 1e3:.2f} ms")


if __name__ == "__main__":
    main()
