"""The HVAC Table 1 row measured in real EnergyPlus: NSAC, PPO and DQN trained in Sinergym.

Each learner trains in ``sinergym:Eplus-5zone-hot-discrete-v1`` (``--env``) with ``--workers``
EnergyPlus workers per seed (its ``num_envs``) for ``--years`` simulated years per seed, then is
evaluated on one greedy year. Its settings are those of its Table 1 cell on the surrogate twin
``HVAC-1Zone-v0`` (``--twin``; the surrogate calibrated on that building, with the same 17
observations and 10 setpoint actions; the twin's preset, e.g. normalised observations), except the env,
the number of envs and, for NSAC, ``stagger_envs`` (a real building's episodes all start on
1 January). ``--config-<algo> FILE`` adds TOML overrides for one learner (e.g. NSAC's
``init_policy`` of a fine-tune from a surrogate-trained or imitated policy).

Every seed is one cell, ``nsac train --seed i --seeds 1`` (host-bound envs run their seeds one
after another anyway), stored in ``results/hvac_real.json`` after it ends. A finished cell is not
trained again, and an interrupted one resumes from its last checkpoint (5 per cell, and one on
SIGINT/SIGTERM or a worker fault past the restart limit), so the hours this row takes survive a
stop. The rule-based controller and the best constant action come from ``results/hvac.json``
(``benchmarks/hvac.py --real``: one real year each). Policies and curves go to
``results/hvac_real/<algo>/seed<i>/``. ``hvac_real.md``, rewritten after every cell, gives each learner's greedy mean ± std
over seeds, every seed's year, the simulated years, the workers and the wall time.

    nsac sinergym setup   # once: EnergyPlus and Sinergym in their own venv
    python benchmarks/hvac_real.py [--algos nsac ppo dqn] [--seeds 3] [--years 10] [--workers 4]
    python benchmarks/hvac_real.py --report-only
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from benchmarks.bench_common import (
    RESULTS,
    OneLineParser,
    Store,
    add_any_code_flag,
    batch_settings,
    fmt,
    make_config,
    run_cell,
)
from envs import hvac
from nsac_jax.running.learners import ALGOS
from nsac_jax.util.errors import UsageError
from nsac_jax.util.files import write_text_atomic
from nsac_jax.util.tomlfile import read_toml

REAL_ENV = "sinergym:Eplus-5zone-hot-discrete-v1"
TWIN = "HVAC-1Zone-v0"
LEARNERS = ("nsac", "ppo", "dqn")
YEAR_STEPS = 365 * hvac.STEPS_PER_DAY


def real_config(algo: str, env_id: str, twin: str, years: float, workers: int, overrides: dict):
    """``algo``'s config on ``env_id``: its ``twin`` cell's settings with the env, ``num_envs =
    workers``, ``years`` simulated years per seed and ``overrides`` (NSAC unstaggered)."""
    steps = max(1, round(years * YEAR_STEPS))
    fields = make_config(algo, twin, steps).to_dict()
    fields.update(env=env_id, num_envs=workers)
    if algo == "nsac":
        fields["stagger_envs"] = False
    return ALGOS[algo].config_cls.from_dict({**fields, **overrides})


def controllers(path: Path) -> dict:
    """The real-EnergyPlus rule-based controller's and best constant action's one-year returns in
    ``path`` (``benchmarks/hvac.py --real``); {} when it has none."""
    real = json.loads(path.read_text()).get("real", {}) if path.exists() else {}
    if "rule_based" not in real or not real.get("constant"):
        return {}
    return {"rule_based": float(real["rule_based"]), "best_constant": float(max(real["constant"]))}


TIE = 0.1
"""A year within this of the best constant's (stored rounded to 0.1) may be that constant's own year (a policy
that takes its action everywhere scores it to float rounding): equal, not above."""


def learner_rows(store: Store, reference: dict) -> list[dict]:
    """One row per learner and setting (algo, env, twin, budget, workers) in ``store``: its seeds'
    greedy years (``returns``), mean, std, worst, how many beat ``reference``'s best constant by
    more than ``TIE`` and how many are within it (None without one), simulated years and mean
    wall minutes per seed."""
    groups: dict[tuple, list[dict]] = {}
    for cell in store.data["cells"].values():
        config = cell["config"]
        group = (cell["algo"], cell["env"], cell["settings"]["twin"], config["total_steps"], config["num_envs"])
        groups.setdefault(group, []).append(cell)
    best_constant = reference.get("best_constant")
    rows = []
    for (algo, env_id, twin, steps, workers), cells in sorted(groups.items()):
        returns = [c["return_per_seed"][0] for c in cells]
        rows.append({"algo": algo, "env": env_id, "twin": twin, "years": steps / YEAR_STEPS, "workers": workers,
                     "returns": returns, "mean": float(np.mean(returns)), "std": float(np.std(returns)),
                     "worst": min(returns), "wall_minutes": sum(c["wall_seconds"] for c in cells) / len(cells) / 60,
                     "above_constant": None if best_constant is None else sum(r > best_constant + TIE for r in returns),
                     "equal_constant": None if best_constant is None else sum(abs(r - best_constant) <= TIE
                                                                              for r in returns)})
    return rows


def above_constant_text(row: dict) -> str:
    """A ``learner_rows`` row's seeds above the best constant as a table cell: ``"2 / 3"``, with
    ``" (1 equal)"`` for years within ``TIE`` of it; ``"—"`` without a reference."""
    if row["above_constant"] is None:
        return "—"
    equal = f" ({row['equal_constant']} equal)" if row["equal_constant"] else ""
    return f"{row['above_constant']} / {len(row['returns'])}{equal}"


def markdown(store: Store, reference: dict) -> str:
    lines = ["# HVAC in real EnergyPlus: learners trained in Sinergym (benchmarks/hvac_real.py)", "",
             "One greedy evaluation year per seed (mean ± std over seeds); each seed trained for the stated simulated "
             "years with the stated EnergyPlus workers (num_envs), with the settings of the learner's Table 1 cell on "
             "the twin surrogate.", "",
             "| learner | env | twin | seeds | simulated years / seed | workers | greedy return | worst seed | "
             "seeds above the best constant | wall time / seed |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for row in learner_rows(store, reference):
        seeds, above = len(row["returns"]), above_constant_text(row)
        lines.append(f"| {row['algo']} | `{row['env']}` | {row['twin']} | {seeds} | {row['years']:.2f} | "
                     f"{row['workers']} | {fmt(row['mean'], row['std'], 1)} | {row['worst']:,.1f} | {above} | "
                     f"{row['wall_minutes']:.1f} min |")
    if reference:
        lines += ["", f"Controllers in real EnergyPlus (one year each, `benchmarks/results/hvac.json`): rule-based "
                      f"{reference['rule_based']:,.1f}, best constant action {reference['best_constant']:,.1f}."]
    lines += ["", "Per seed (greedy year, parameters or none, wall time):", ""]
    for key, c in sorted(store.data["cells"].items()):
        size = f", {c['parameters_per_seed'][0]} parameters" if "parameters_per_seed" in c else ""
        lines.append(f"- {key}: {c['return_per_seed'][0]:,.1f}{size}, {c['wall_seconds'] / 60:.1f} min")
    return "\n".join(lines) + "\n"


def write_report(store: Store, out: Path) -> str:
    """Rewrite ``out``'s ``.md`` report from the store (after every cell, so a long run shows its
    progress) -> its text."""
    text = markdown(store, controllers(RESULTS / "hvac.json"))
    write_text_atomic(out.with_suffix(".md"), text)
    return text


def main(argv=None) -> int:
    parser = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algos", nargs="+", default=list(LEARNERS), choices=LEARNERS)
    parser.add_argument("--seeds", type=int, default=3, help="seeds 0..N-1 per learner (default 3)")
    parser.add_argument("--years", type=float, default=10.0, help="simulated training years per seed (default 10)")
    parser.add_argument("--workers", type=int, default=4, help="EnergyPlus workers per seed, num_envs (default 4)")
    parser.add_argument("--env", default=REAL_ENV, help=f"the env trained and evaluated in (default {REAL_ENV})")
    parser.add_argument("--twin", default=TWIN, help=f"whose Table 1 settings each learner takes (default {TWIN})")
    for algo in LEARNERS:
        parser.add_argument(f"--config-{algo}", type=Path, metavar="FILE", help=f"TOML overrides of {algo}'s config")
    parser.add_argument("--out", type=Path, default=RESULTS / "hvac_real.json")
    parser.add_argument("--report-only", action="store_true", help="rewrite hvac_real.md from the store, train nothing")
    add_any_code_flag(parser)
    args = parser.parse_args(argv)
    for name in ("seeds", "workers"):
        if getattr(args, name) < 1:
            parser.error(f"--{name}: expected an integer >= 1, got {getattr(args, name)}")
    if not (args.years > 0 and math.isfinite(args.years)):
        parser.error(f"--years: expected a number > 0, got {args.years}")
    store = Store(args.out, args.any_code)
    configs = {}
    for algo in [] if args.report_only else args.algos:
        path = getattr(args, f"config_{algo}")
        try:
            overrides = {} if path is None else read_toml(path, f"--config-{algo}")
            configs[algo] = real_config(algo, args.env, args.twin, args.years, args.workers, overrides)
        except (UsageError, ValueError, TypeError) as err:
            parser.error(f"{algo}: {err}")
    for algo, config in configs.items():
        for seed in range(args.seeds):
            key = f"{algo}|seed{seed}"
            settings = {**batch_settings(1, seed, 1, config), "twin": args.twin}
            if store.get(key, settings):
                print(f"[{key}] done already, skipped", flush=True)
                continue
            record = run_cell(algo, config, 1, 1, lambda m, k=key: print(f"[{k}] {m}", flush=True), base_seed=seed,
                              out=args.out.parent / args.out.stem / algo / f"seed{seed}",
                              checkpoints=store.checkpoint_dir(key, settings))
            store.put(key, settings, record)
            write_report(store, args.out)
            print(f"[{key}] greedy year {record['return_per_seed'][0]:,.1f} ({record['wall_seconds'] / 60:.1f} min)",
                  flush=True)
    print(write_report(store, args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
