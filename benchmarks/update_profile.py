"""Where the time of one NSAC update goes, at 1, 8 and 32 vmapped seeds (speed issue, part 1).

(Not ``benchmarks/profile.py``, the name the issue gave: a script run from ``benchmarks/`` puts
that folder first on ``sys.path``, where a ``profile.py`` shadows the standard library's
``profile`` module, which ``cProfile`` and so numba and fastogb import: ``ogb_fit.py`` failed.)

Trains each env for ``--warm-updates`` updates first (so every ensemble is full and the step
replaces rules, as in most of a run), then times, on that state, the very stage functions that
``Trainer.update`` composes, each jitted and vmapped over the seeds, best of ``--repeats`` calls
after a compiling one:

| stage | function |
| --- | --- |
| rollout | ``Trainer.rollout``: S steps of E envs with the rule policy (sampling, log-probs, env steps) |
| critic | ``Trainer.critic_update``: values, advantages and the critic's Adam epochs |
| thresholds | ``Trainer.search_batch(Trainer.actor_batch(...))``: the boosting batch, mostly per-feature quantile thresholds and the candidates' extents |
| gradient | ``boosting.score_gradient``: per-sample gradient of the policy loss w.r.t. the scores |
| search | ``boosting.search_rules``: the OGB search of one rule per action (basis, projection, conjunctions) |
| refit | ``boosting.refit_weights``: one fully corrective Newton refit |
| boost step | ``boosting.boost_step``: the whole actor step (2 refits, gradient, search, 2 losses) |
| update | ``Trainer.update``: all of it, as training runs it |

"replacement overhead" = boost step - (gradient + search + refit): what the current ensemble's
refit and the keep-or-swap choice cost beyond one plain grow step. Stages are timed apart, so
their sum need not equal the update (fusion across stage boundaries, dispatch). Writes
``results/profile.json`` and ``results/profile.md``. Timings are wall times on this machine:
compare the shares, and rerun on a quiet machine before quoting absolute figures.

    python benchmarks/update_profile.py [--envs CartPole-v1 Acrobot-v1] [--seeds 1 8 32] [--repeats 5] [--report-only]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from benchmarks.bench_common import make_config
from nsac_jax.core import boosting
from nsac_jax.running.runner import run_training
from nsac_jax.util.files import write_json_atomic, write_text_atomic

RESULTS = Path(__file__).parent / "results"
STAGES = ("rollout", "critic", "thresholds", "gradient", "search", "refit", "boost step", "update")


def best_time(fn, args, repeats: int) -> float:
    """Best wall time of ``fn(*args)`` over ``repeats`` calls, after one compiling call (seconds)."""
    jax.block_until_ready(fn(*args))
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - start)
    return best


def stage_functions(trainer):
    """Each stage as ``(state, traj, advantages, batch) -> its whole output`` (nothing for XLA to
    drop as unused), for one seed (vmapped by the caller)."""
    cfg = trainer.search

    def prepare(state):
        """The inputs later stages see: (state after rollout, traj, advantages, batch)."""
        key_r, key_c = jax.random.split(state.key)
        runner, traj, _, state = trainer.rollout(key_r, state)
        adv, state, _ = trainer.critic_update(key_c, state, traj)
        return state.replace(runner=runner), traj, adv, trainer.search_batch(trainer.actor_batch(traj, adv))

    def loss(state):
        return trainer.actor_loss(state)

    return prepare, {
        "rollout": lambda s, traj, adv, batch: trainer.rollout(s.key, s),
        "critic": lambda s, traj, adv, batch: trainer.critic_update(s.key, s, traj),
        "thresholds": lambda s, traj, adv, batch: trainer.search_batch(trainer.actor_batch(traj, adv)),
        "gradient": lambda s, traj, adv, batch: boosting.score_gradient(s.ensemble, batch, loss(s), cfg.shared),
        "search": lambda s, traj, adv, batch: boosting.search_rules(
            s.ensemble, batch, boosting.score_gradient(s.ensemble, batch, loss(s), cfg.shared), cfg),
        "refit": lambda s, traj, adv, batch: boosting.refit_weights(s.ensemble, batch, loss(s), cfg),
        "boost step": lambda s, traj, adv, batch: boosting.boost_step(s.ensemble, batch, loss(s), cfg),
        "update": lambda s, traj, adv, batch: trainer.update(s),
    }


@dataclasses.dataclass
class PreparedCell:
    """A trained state's stage inputs and each stage jitted and vmapped over the seeds, ready to
    time (``time_stages``); ``record`` describes the cell."""

    functions: dict
    inputs: tuple
    record: dict


def prepare_cell(env_id: str, seeds: int, warm_updates: int, stages: tuple[str, ...] = STAGES,
                 **overrides) -> PreparedCell:
    """Train ``seeds`` seeds of ``env_id``'s preset (with config ``overrides``) for ``warm_updates``
    updates and jit ``stages`` on that state."""
    config = make_config("nsac", env_id, 1, **overrides)
    config = make_config("nsac", env_id, warm_updates * config.steps_per_update, **overrides)
    outcome = run_training(config, seeds, 0, log=lambda m: None)
    trainer, state = outcome.trainer, outcome.state
    prepare, functions = stage_functions(trainer)
    record = {"env": env_id, "seeds": seeds, "num_envs": config.num_envs, "rollout_steps": config.rollout_steps,
              "steps_per_update": config.steps_per_update, "num_rules": config.num_rules,
              "max_conditions": config.max_conditions, "num_thresholds": config.num_thresholds,
              "obs_dim": trainer.obs_dim, "num_actions": trainer.num_actions,
              "rules_used": int(jnp.sum(state.ensemble.rule_mask)) / seeds}
    return PreparedCell({name: jax.jit(jax.vmap(functions[name])) for name in stages},
                        jax.jit(jax.vmap(prepare))(state), record)


def time_stages(cell: PreparedCell, repeats: int) -> dict:
    """Milliseconds per stage of a prepared cell, best of ``repeats`` (search less its gradient)."""
    ms = {name: 1e3 * best_time(fn, cell.inputs, repeats) for name, fn in cell.functions.items()}
    if "gradient" in ms and "search" in ms:
        ms["search"] -= ms["gradient"]  # the search stage recomputes the gradient
    return ms


def profile_cell(env_id: str, seeds: int, warm_updates: int, repeats: int) -> dict:
    """Every stage of one cell -> its record with ``ms`` per stage and the derived figures."""
    cell = prepare_cell(env_id, seeds, warm_updates)
    ms = time_stages(cell, repeats)
    return {**cell.record, "ms": ms,
            "replacement_overhead_ms": ms["boost step"] - (ms["gradient"] + ms["search"] + ms["refit"]),
            "env_steps_per_second": seeds * cell.record["steps_per_update"] / (ms["update"] / 1e3),
            "jax_version": jax.__version__, "cpu_count": os.cpu_count(), "load_average": os.getloadavg()[0]}


def report(cells: list[dict]) -> str:
    lines = ["# One NSAC update, stage by stage", "",
             "Milliseconds per update (all seeds together, vmapped), best of the repeats; share = stage / update. "
             "Generated by `benchmarks/update_profile.py`; load average at the time in the last column.", "",
             "| env | seeds | " + " | ".join(STAGES) + " | replacement overhead | env steps/s | load |",
             "|---" * (len(STAGES) + 5) + "|"]
    for c in cells:
        ms = c["ms"]
        row = " | ".join(f"{ms[s]:.1f} ({100 * ms[s] / ms['update']:.0f}%)" if s != "update" else f"{ms[s]:.1f}"
                         for s in STAGES)
        lines.append(f"| {c['env']} | {c['seeds']} | {row} | {c['replacement_overhead_ms']:.1f} "
                     f"({100 * c['replacement_overhead_ms'] / ms['update']:.0f}%) | {c['env_steps_per_second']:,.0f} | "
                     f"{c['load_average']:.1f} |")
    first = cells[0]
    lines += ["", f"Shapes: E x S = {first['num_envs']} x {first['rollout_steps']} states per update and seed, "
              f"K = {first['num_rules']} rules per action, C = {first['max_conditions']}, "
              f"{first['num_thresholds']} thresholds per feature (each env's preset)."]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", nargs="+", default=["CartPole-v1", "Acrobot-v1"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 8, 32])
    ap.add_argument("--warm-updates", type=int, default=40, help="updates trained before timing (fills the ensembles)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--report-only", action="store_true", help="rewrite profile.md from profile.json")
    args = ap.parse_args()
    if args.report_only:
        write_text_atomic(RESULTS / "profile.md", report(json.loads((RESULTS / "profile.json").read_text())["cells"]))
        return
    cells = []
    for env_id in args.envs:
        for seeds in args.seeds:
            cell = profile_cell(env_id, seeds, args.warm_updates, args.repeats)
            cells.append(cell)
            print(f"{env_id} x {seeds} seeds: " + ", ".join(f"{k} {v:.1f} ms" for k, v in cell["ms"].items()), flush=True)
            write_json_atomic(RESULTS / "profile.json", {"cells": cells})
    text = report(cells)
    write_text_atomic(RESULTS / "profile.md", text)
    print(text)


if __name__ == "__main__":
    main()
