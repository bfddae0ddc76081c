"""Hyperparameter sweeps: every (grid point, seed) pair is one run of a single vmapped batch,
sharded over devices (and processes) like ``nsac train``'s seeds (:mod:`nsac_jax.running.sharding`).

Only settings that leave every array shape unchanged can vary inside one compiled batch
(:data:`SWEEPABLE`); they reach the compiled code as traced scalars: :func:`with_hyper` swaps
them into a copy of the trainer's config inside the traced function, so the trainer's own code
(``c.gamma``, ``optax.adam(c.critic_lr)``, ...) reads a tracer where it read a Python float.
Shape-changing settings (rules, envs, rollout steps, ...) are fixed for the whole sweep.

Seed ``s`` of every grid point uses the PRNG stream of ``nsac train --seed S0`` seed ``s``, the
same chunks of updates and the same evaluation keys (all from :mod:`nsac_jax.running.runner`).
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import time

import jax
import numpy as np

from nsac_jax.running import sharding
from nsac_jax.running.learners import ALGOS
from nsac_jax.running.runner import chunk_size, evaluate_runs, seed_keys
from nsac_jax.util.errors import UsageError

SWEEPABLE = ("gamma", "gae_lambda", "critic_lr", "actor_reg", "kl_coef", "entropy_coef", "ogb_eps", "warm_start_lr")


def with_hyper(trainer, hyper: dict):
    """A copy of ``trainer`` whose config has the (traced) scalars ``hyper`` in place of its
    fields. Bypasses the config's constructor, so no validation sees a tracer."""
    config = copy.copy(trainer.config)
    for name, value in hyper.items():
        object.__setattr__(config, name, value)
    return dataclasses.replace(trainer, config=config)


def grid_points(grid: dict) -> list[dict]:
    """Cartesian product of ``{name: [values]}`` in the given key order -> list of {name: value}."""
    for name, values in grid.items():
        if name not in SWEEPABLE:
            raise UsageError(f"grid: {name!r} cannot vary inside one compiled sweep; sweepable: {', '.join(SWEEPABLE)}")
        if not isinstance(values, list) or not values:
            raise UsageError(f"grid: {name} expected a non-empty list of numbers, got {values!r}")
    names = list(grid)
    return [dict(zip(names, combo)) for combo in itertools.product(*(grid[n] for n in names))]


def run_sweep(base_config, grid: dict, num_seeds: int, base_seed: int = 0, eval_episodes: int = 20,
              devices: int | None = None, algo: str = "nsac", log=print) -> dict:
    """Train every grid point x seed; -> {"rows": one dict per grid point, plus run facts}."""
    if not dataclasses.is_dataclass(base_config) or algo != "nsac":
        raise UsageError("sweep: only --algo nsac is supported")
    points = grid_points(grid)
    for point in points:  # each point must be a valid config on its own
        try:
            dataclasses.replace(base_config, **point)  # validated at construction
        except (ValueError, TypeError) as e:
            raise UsageError(f"grid point {point}: {e}") from None
    trainer = ALGOS[algo].make_trainer(base_config)
    names = list(grid)
    num_runs = len(points) * num_seeds
    plan = sharding.plan_seeds(num_runs, devices, num_envs=base_config.num_envs)
    keys = seed_keys(base_seed, num_seeds)[np.tile(np.arange(num_seeds), len(points))]
    hyper = {n: np.repeat(np.asarray([p[n] for p in points], np.float32), num_seeds) for n in names}
    updates = base_config.num_updates
    chunk = chunk_size(updates)

    t0 = time.perf_counter()
    keys_s, hyper_s = plan.put(keys), plan.put(hyper)
    init = plan.compile(lambda k, h: with_hyper(trainer, h).init(k), keys_s, hyper_s)
    state = init(keys_s, hyper_s)
    run = plan.compile(lambda s, h, first: with_hyper(trainer, h).run(s, chunk, None, first), state, hyper_s,
                       plan.put_shared(np.int32(0)), shared=1)
    compile_seconds = time.perf_counter() - t0
    log(f"sweep: {len(points)} grid point(s) x {num_seeds} seed(s) = {num_runs} runs on {plan.num_devices} device(s), "
        f"{updates} updates each; compiled in {compile_seconds:.1f} s")
    t1 = time.perf_counter()
    returns = []
    for done in range(chunk, updates + 1, chunk):
        state, metrics = run(state, hyper_s, plan.put_shared(np.int32(done - chunk)))
        returns.append(plan.gather(metrics["return_mean"]))
        log(f"sweep: update {done}/{updates}  return {np.nanmean(returns[-1][:, -1]):.2f}")
    train_seconds = time.perf_counter() - t1
    curves = np.concatenate(returns, axis=1)  # [runs, updates]

    final = np.full(num_runs, np.nan)
    if eval_episodes > 0:
        final = evaluate_runs(trainer, plan.gather(state), keys, eval_episodes, plan).mean(axis=1)
    rows = []
    for g, point in enumerate(points):
        sl = slice(g * num_seeds, (g + 1) * num_seeds)
        f, last = final[sl], curves[sl, -1]
        rows.append({
            "point": g, **{n: float(point[n]) for n in names}, "seeds": num_seeds,
            "final_return_mean": None if eval_episodes == 0 else float(f.mean()),
            "final_return_std": None if eval_episodes == 0 else float(f.std()),
            "final_return_per_seed": None if eval_episodes == 0 else [float(v) for v in f],
            "train_return_last_mean": float(np.nanmean(last)) if np.isfinite(last).any() else None,
        })
    return {
        "env": base_config.env, "algo": algo, "grid": {n: list(grid[n]) for n in names}, "seeds": num_seeds,
        "base_seed": base_seed, "runs": num_runs, "total_env_steps": updates * base_config.steps_per_update,
        "compile_seconds": compile_seconds, "train_seconds": train_seconds,
        "env_steps_per_second": num_runs * updates * base_config.steps_per_update / max(train_seconds, 1e-9),
        "devices": [str(d) for d in plan.mesh.devices.flat], "processes": jax.process_count(),
        "jax_version": jax.__version__, "config": base_config.to_dict(), "rows": rows,
        "curves": curves,
    }
