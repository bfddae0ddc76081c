"""The NSAC paper's Table 1 from this package: every learner on every environment, N seeds each.

    python benchmarks/table1.py [--quick] [--seeds 10] [--envs ...] [--algos ...] [--episodes 100] [--out DIR]
                                [--policies DIR]

Learners: ``qtable``, ``dqn``, ``rainbow``, ``a2c``, ``ppo`` (RL-Zoo defaults per env where the zoo has
them, see nsac_jax/baselines/), ``sympol`` and ``dsdt`` (the tree actors, the SYMPOL authors'
tuned values, nsac_jax/baselines/trees.py; their cells add the pruned tree's node count, which
the interpretability comparison puts beside NSAC's parameters) and ``nsac`` (its per-env preset), each trained by the same
``run_training`` as ``nsac train`` with the seeds vmapped, then evaluated greedily: the mean
return of ``--episodes`` episodes per seed (HVAC: 5 one-year episodes), and on Blackjack-v1 the
exact expected return of the greedy policy (dynamic programming over the infinite deck).
Budgets (env steps per seed): CartPole-v1 500k, Acrobot-v1 and MountainCar-v0 1M, Blackjack-v1
1M, the four Postman rows 2M (Postman-v0 and Postman-Fixed-v0, each unmasked and with
``action_mask = true``: rows ``Postman-v0/masked``, ``Postman-Fixed-v0/masked``), HVAC surrogates 20 simulated years (700,800); except DQN on the three
classic-control tasks, which trains for the RL-Zoo budget its tuned schedule assumes (CartPole 50k,
Acrobot 100k, MountainCar 120k; marked † in the table), and Rainbow there (``rainbow``, Dopamine's
classic-control values, nsac_jax/baselines/rainbow.py), capped for CPU time at CartPole 30k,
Acrobot 100k, MountainCar 100k (marked ‡), and ``sdsac``/``sacbbf`` (discrete soft actor-critic,
nsac_jax/baselines/sac.py), capped at 100k (CartPole, Acrobot), 120k (MountainCar) and 200k
elsewhere (marked ‡). A cell with fewer seeds than its row says so.

Writes ``benchmarks/results/table1.json`` and ``table1.md`` (``table1_quick.*`` with
``--quick``): mean ± std over seeds per cell, the best of each row in bold, the optimal value
where one is known (Blackjack, Postman), the paper's own numbers (quoted; only those listed in
/work/shared/REFERENCE.md are filled in), each cell's wall time, and the HVAC row measured in real
EnergyPlus (``benchmarks/hvac_real.py``'s stores ``hvac_real.json``, learners from no rules, and
``hvac_real_rbc_anchor.json``, NSAC from the imitated RBC; beside the RBC and the best constant
action of ``hvac.json``), which this script reports but does not train. A cell already in the JSON
with the same settings (seeds, budget, episodes and the full resolved config) is not recomputed, so an interrupted run resumes where it stopped.
An NSAC cell that ``benchmarks/robustness.py`` already ran with the same settings (its seeds
0-9 batch, the same resolved config and episodes) is taken from ``robustness.json`` rather than
trained again; the cell records ``reused_from``. ``--policies DIR`` keeps what each trained cell
learnt: its ``policy_seed{i}.json`` files and curves in ``DIR/<row>_<algo>/`` (a row's ``/`` as ``_``).

``--quick``: 2 seeds, 16k env steps (HVAC: 7-day episodes, 8k steps), 10 evaluation episodes,
on CartPole-v1, Blackjack-v1 and HVAC-1Zone-v0 only: a smoke test of every learner and every
kind of env (classic control, integer observations, HVAC) in a few minutes.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax

from benchmarks.bench_common import (
    RESULTS,
    Store,
    add_any_code_flag,
    batch_settings,
    cell_settings,
    fmt,
    make_config,
    register_short_hvac,
    run_cell,
)
from benchmarks.hvac_real import above_constant_text, controllers, learner_rows
from envs import blackjack, postman
from nsac_jax.baselines.dqn import DQNConfig
from nsac_jax.util.files import write_text_atomic

ALGOS = ("qtable", "dqn", "rainbow", "a2c", "ppo", "sdsac", "sacbbf", "sympol", "dsdt", "nsac")
ALGO_NAMES = {"qtable": "Q-table", "dqn": "DQN", "rainbow": "Rainbow", "a2c": "A2C", "ppo": "PPO", "sdsac": "SDSAC",
              "sacbbf": "SACBBF", "sympol": "SYMPOL", "dsdt": "D-SDT", "nsac": "NSAC"}
BUDGETS = {
    "CartPole-v1": 500_000, "Acrobot-v1": 1_000_000, "MountainCar-v0": 1_000_000, "Blackjack-v1": 1_000_000,
    "Postman-v0": 2_000_000, "Postman-v0/masked": 2_000_000, "Postman-Fixed-v0": 2_000_000,
    "Postman-Fixed-v0/masked": 2_000_000, "HVAC-1Zone-v0": 20 * 35_040, "HVAC-5Zone-v0": 20 * 35_040,
}
# Rows that are an env with config overrides for every learner: row -> (env id, overrides).
ROW_CONFIGS = {"Postman-v0/masked": ("Postman-v0", {"action_mask": True}),
               "Postman-Fixed-v0/masked": ("Postman-Fixed-v0", {"action_mask": True})}
# DQN's zoo hyperparameters (exploration_fraction, train_freq, gradient_steps) are tuned to the
# zoo's own budgets; at one gradient step per env step, Acrobot's 1M steps would take ~4 h per
# 10-seed cell on this 2-core machine. So DQN trains for the zoo budget where the zoo has one.
DQN_ZOO_BUDGET = {env: values["total_steps"] for env, values in DQNConfig.ZOO.items()}
# Rainbow (one 51-atom gradient step of batch 128 per 4 env steps, Dopamine's schedule) ran at
# ~120-500 env steps/s for all vmapped seeds together on the shared 2-core machine, so its
# classic-control cells are capped (Dopamine trains 500k steps) to what that allowed. Marked ‡.
RAINBOW_BUDGET = {"CartPole-v1": 30_000, "Acrobot-v1": 100_000, "MountainCar-v0": 100_000}
# The discrete-SAC learners (SDSAC, SACBBF) run three to four networks per gradient step, one
# step per 4 env steps: the rows' budgets would take hours per 10-seed cell on this machine, so
# they train for a capped budget (marked ‡): DQN's zoo budgets on classic control, else 200k.
SAC_ALGOS = ("sdsac", "sacbbf")
SAC_BUDGET = {"CartPole-v1": 100_000, "Acrobot-v1": 100_000, "MountainCar-v0": 120_000}
SAC_BUDGET_OTHERS = 200_000
QUICK_ENVS = ("CartPole-v1", "Blackjack-v1", "HVAC-1Zone-v0")
QUICK_STEPS, QUICK_HVAC_STEPS, QUICK_HVAC_DAYS = 16_384, 8_192, 7

PAPER_COLUMNS = ("Q-table", "DQN", "A2C", "PPO", "SDSAC", "SACBBF", "Rainbow", "SYMPOL", "pi_affine-D", "D-SDT", "NSAC")
# The paper's Table 1 (its own numbers) as far as REFERENCE.md lists them; the rest are not available here.
PAPER = {
    "MountainCar-v0": {"DQN": (-135.07, None), "SDSAC": (-141.76, 13.91), "SACBBF": (-139.23, 17.62), "SYMPOL": (-200.0, 0.0), "pi_affine-D": (-200.0, 0.0),
                       "D-SDT": (-200.0, 0.0), "NSAC": (-132.25, 16.08)},
    "Acrobot-v1": {"PPO": (-82.63, None), "SDSAC": (-85.124, 7.82), "SACBBF": (-88.708, 7.12), "SYMPOL": (-80.02, 4.28), "pi_affine-D": (-425.47, 56.81),
                   "D-SDT": (-212.31, 4.19), "NSAC": (-87.71, 6.95)},
    "CartPole-v1": {"SDSAC": (487.61, 2.71), "SACBBF": (481.07, 10.76), "SYMPOL": (500.0, 0.0), "pi_affine-D": (109.0, 76.82), "D-SDT": (498.53, 2.12),
                    "NSAC": (499.14, 1.91)},
    "Blackjack-v1": {"SDSAC": (-0.07, 0.02), "SACBBF": (-0.06, 0.01), "SYMPOL": (-0.06, 0.01), "pi_affine-D": (-0.08, 0.01), "D-SDT": (-0.08, 0.02),
                     "NSAC": (0.06, 0.01)},
    "Postman-v0": {"Q-table": (35.24, None), "SDSAC": (34.91, 2.86), "SACBBF": (31.12, 3.77), "SYMPOL": (25.34, 3.42), "pi_affine-D": (15.23, 4.91),
                   "D-SDT": (18.91, 6.28), "NSAC": (27.14, 3.38)},
    "HVAC-1Zone-v0": {"SYMPOL": (-1_478_783.0, 65_293.0), "pi_affine-D": (-1_895_286.0, 42_873.0),
                      "D-SDT": (-1_862_537.0, 29_763.0), "NSAC": (-1_251_321.0, None)},
    "HVAC-5Zone-v0": {"SYMPOL": (-1_586_352.0, 65_792.0), "pi_affine-D": (-1_969_635.0, 45_241.0),
                      "D-SDT": (-1_876_374.0, 33_468.0), "NSAC": (-1_463_601.0, None)},
}
# The paper's Rainbow column (REFERENCE.md), now that a measured Rainbow column sits beside it.
RAINBOW_PAPER = {"MountainCar-v0": (-137.76, 39.47), "Acrobot-v1": (-89.753, 8.98), "CartPole-v1": (498.53, 2.12),
                 "Blackjack-v1": (-0.06, 0.02), "Postman-v0": (34.67, 4.68), "HVAC-1Zone-v0": (-1_465_732.0, 785_732.0),
                 "HVAC-5Zone-v0": (-1_602_142.0, 342_612.0)}
for _env, _figure in RAINBOW_PAPER.items():
    PAPER.setdefault(_env, {})["Rainbow"] = _figure
PAPER_NOTES = [
    "SYMPOL's own paper (ICLR 2025) reports CartPole-v1 500 with 39.4 nodes and Acrobot-v1 -80 with 78.6 nodes, "
    "and D-SDT CartPole 128 (14.2 nodes) and Acrobot -205 (17.0); the NSAC paper's D-SDT column differs from those.",
    "SDSAC: the paper cites Kong et al. 2021; we run Stable Discrete SAC of Zhou et al. (arXiv 2209.10081), the "
    "method of that name (nsac_jax/baselines/sac.py says why). SACBBF: Zhang et al. 2024 (arXiv 2407.11044), "
    "without BBF's pixel-specific parts (SPR, augmentation, CNN) and at our replay ratio.",
    "pi_affine-D (Qiu & Zhu 2022) has no learner here: it stays a quoted column (README, 'Tree policies').",
    "Blackjack-v1: the paper reports -0.06 for most other columns (not itemised in REFERENCE.md) and +0.06 ± 0.01 "
    "for NSAC; a positive expected return is impossible under gymnasium's Blackjack-v1 rules (sab=True).",
    "HVAC: the paper's numbers are yearly returns of real Sinergym/EnergyPlus; ours are the jittable surrogates "
    "(same observation, action and reward design, different simulator): compare within our rows only.",
    "Postman: the paper's Postman task is not specified to the letter; ours is envs/postman.py (5x5 grid, 3 letters).",
]


def algo_budget(algo: str, row: str, row_budget: int) -> int:
    """Env steps per seed of ``algo`` in ``row`` (the row's budget unless capped: †, ‡)."""
    if algo == "dqn":
        return min(row_budget, DQN_ZOO_BUDGET.get(row, row_budget))
    if algo == "rainbow":
        return min(row_budget, RAINBOW_BUDGET.get(row, row_budget))
    if algo in SAC_ALGOS:
        return min(row_budget, SAC_BUDGET.get(row, SAC_BUDGET_OTHERS))
    return row_budget


def double_dagger(algo: str, row: str) -> bool:
    """Whether ``algo``'s cell in ``row`` trains for a capped budget marked ‡."""
    return (algo == "rainbow" and row in RAINBOW_BUDGET) or algo in SAC_ALGOS


def row_env(row: str) -> str:
    """The env id a row trains on."""
    return ROW_CONFIGS.get(row, (row, {}))[0]


def optimal_values(store: Store, rows) -> dict:
    """Optimal expected returns per env (Blackjack: exact DP; Postman-v0: exact DP averaged over
    1000 layouts; Postman-Fixed-v0: exact DP averaged over every start cell), cached. Masks leave
    the optimum unchanged, so a masked row shares its env's."""
    cached = dict(store.data.get("optimal", {}))
    for env_id in dict.fromkeys(row_env(r) for r in rows):
        if env_id in cached:
            continue
        if env_id == "Blackjack-v1":
            cached[env_id] = blackjack.optimal_policy_value(blackjack.EnvParams(sab=True, natural=False))[0]
        elif env_id == "Postman-v0":
            cached[env_id] = postman.optimal_return(postman.EnvParams(), jax.random.key(0), 1000)
        elif env_id == "Postman-Fixed-v0":
            cached[env_id] = postman.optimal_return(postman.EnvParams(layout=postman.FIXED_LAYOUT), jax.random.key(0))
    store.meta(optimal=cached)
    return cached


# The real-EnergyPlus runs of benchmarks/hvac_real.py in the report: (store file, how each learner started).
REAL_ENERGYPLUS = (("hvac_real.json", "no rules (its Table 1 settings on HVAC-1Zone-v0)"),
                   ("hvac_real_rbc_anchor.json", "the imitated RBC, `anchor_kl = 0.05` (hvac_real_rbc_anchor.toml)"))


def real_energyplus_lines(results: Path) -> list[str]:
    """The report's section on the learners trained and evaluated in real EnergyPlus
    (``benchmarks/hvac_real.py``'s stores in ``results``), beside the rule-based controller and the
    best constant action; [] when no store has a cell."""
    reference = controllers(results / "hvac.json")
    rows = [(row, start) for name, start in REAL_ENERGYPLUS if (results / name).exists()
            for row in learner_rows(Store(results / name, any_code=True), reference)]
    if not rows:
        return []
    lines = ["", f"## HVAC in real EnergyPlus (`{rows[0][0]['env']}`, benchmarks/hvac_real.py)", "",
             "Trained and evaluated in EnergyPlus itself (Sinergym): each seed trains for the stated simulated years "
             "with the stated EnergyPlus workers, then runs one greedy year. The controllers run one year each "
             "(benchmarks/hvac.py --real).", "",
             "| learner | starts from | seeds | simulated years / seed | workers | greedy year, mean ± std | worst seed "
             "| seeds above the best constant | wall time / seed |", "|---" * 9 + "|"]
    for row, start in rows:
        seeds, above = len(row["returns"]), above_constant_text(row)
        lines.append(f"| {ALGO_NAMES[row['algo']]} | {start} | {seeds} | {row['years']:.2f} | {row['workers']} | "
                     f"{fmt(row['mean'], row['std'], 1)} | {row['worst']:,.1f} | {above} | {row['wall_minutes']:.1f} min |")
    for name, key in (("rule-based controller (RBC)", "rule_based"), ("best constant action", "best_constant")):
        if key in reference:
            lines.append(f"| {name} | — | — | — | — | {reference[key]:,.1f} | — | — | — |")
    return lines


def markdown(store: Store, env_ids, algos, quick: bool, short_ids: dict, real_energyplus: list[str] = ()) -> str:
    cells = store.data["cells"]
    optimal = store.data.get("optimal", {})
    title = "Table 1 (quick smoke-test settings: not comparable to the paper)" if quick else "Table 1, reproduced"
    lines = [f"# {title}", "",
             "Greedy return, mean ± std over seeds (Blackjack: exact expected return of the greedy policy). "
             "Best of each row in bold (higher is better). Written by benchmarks/table1.py.", ""]
    lines += ["| env | steps/seed | seeds | " + " | ".join(ALGO_NAMES[a] for a in algos) + " | optimal | NSAC rank |",
              "|---" * (len(algos) + 5) + "|"]
    for env_id in env_ids:
        run_id = short_ids.get(env_id, env_id)
        recs = [cells.get(f"{run_id}|{a}") for a in algos]
        means = [r["return_mean"] for r in recs if r]
        best = max(means) if means else None
        row = []
        row_seeds = next((r["seeds"] for r in recs if r), None)
        for a, r in zip(algos, recs):
            if not r:
                row.append("—")
                continue
            text = fmt(r["return_mean"], r["return_std"], 3 if env_id == "Blackjack-v1" else 2)
            text = f"**{text}**" if r["return_mean"] == best else text
            text += f" † ({r['env_steps_per_seed'] // 1000}k)" if a == "dqn" and env_id in DQN_ZOO_BUDGET else ""
            text += f" ‡ ({r['env_steps_per_seed'] // 1000}k)" if double_dagger(a, env_id) and not quick else ""
            text += f" ({r['seeds']} seeds)" if r["seeds"] != row_seeds else ""
            text += f" [{r['nodes_mean']:.1f} nodes]" if "nodes_mean" in r else ""
            text += f" [{r['parameters_mean']:.1f} params]" if a == "nsac" and "parameters_mean" in r else ""
            row.append(text)
        nsac = cells.get(f"{run_id}|nsac")
        rank = (1 + sum(m > nsac["return_mean"] for m in means)) if nsac and "nsac" in algos else None
        any_rec = next((r for r in recs if r), None)
        label = env_id + (f" ({QUICK_HVAC_DAYS}-day episodes)" if run_id != env_id else "")
        steps = f"{any_rec['env_steps_per_seed']:,}" if any_rec else "—"
        seeds = str(any_rec["seeds"]) if any_rec else "—"
        opt = optimal.get(row_env(env_id))
        lines.append(f"| {label} | {steps} | {seeds} | " + " | ".join(row) + f" | {fmt(opt, None, 4) if opt is not None else '—'} |"
                     + f" {rank if rank else '—'} |")
    lines += ["", "† DQN trained for the RL-Zoo budget its tuned schedule assumes (in brackets), not the row's.",
              "‡ Rainbow, SDSAC and SACBBF trained for a capped budget (in brackets; benchmarks/table1.py "
              "RAINBOW_BUDGET, SAC_BUDGET): the row's would take hours per 10-seed cell on this machine.",
              "[nodes]: SYMPOL's and D-SDT's trees, internal + leaf nodes after removing unreachable and redundant "
              "nodes (parameters: one per threshold plus one per leaf, the same number); [params]: NSAC's parameters.",
              "NSAC rank: its place among the learners of the row (1 = best).",
              "— in the SYMPOL and D-SDT columns: not run (the wall-time table below has the times of the tree "
              "cells that were). The authors tuned neither learner for Blackjack, the 2M Postman rows or the "
              "20-year HVAC rows (Blackjack's cells run their argument defaults; README, \"Tree policies\", "
              "says what they learn there)."]
    lines += list(real_energyplus)
    lines += ["", "## Wall time per cell (s: compile + train + evaluation, all seeds together)", "",
              "| env | " + " | ".join(ALGO_NAMES[a] for a in algos) + " |", "|---" * (len(algos) + 1) + "|"]
    for env_id in env_ids:
        run_id = short_ids.get(env_id, env_id)
        recs = [cells.get(f"{run_id}|{a}") for a in algos]
        lines.append(f"| {env_id} | " + " | ".join(f"{r['wall_seconds']:.0f}" if r else "—" for r in recs) + " |")
    total = sum(r["wall_seconds"] for r in cells.values())
    lines += ["", f"Total wall time of the cells in this file: {total / 60:.1f} min.", "",
              "## The paper's Table 1 (quoted, its own numbers; — = not available in REFERENCE.md)", "",
              "| env | " + " | ".join(PAPER_COLUMNS) + " |", "|---" * (len(PAPER_COLUMNS) + 1) + "|"]
    for env_id in env_ids:
        paper = PAPER.get(env_id, {})
        lines.append(f"| {env_id} | " + " | ".join(fmt(*paper[c]) if c in paper else "—" for c in PAPER_COLUMNS) + " |")
    lines += [""] + [f"- {note}" for note in PAPER_NOTES]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="small smoke-test version (default: off)")
    parser.add_argument("--seeds", type=int, default=None, help="seeds per cell (default 10; --quick 2)")
    parser.add_argument("--envs", nargs="+", default=None, help=f"subset of {', '.join(BUDGETS)}")
    parser.add_argument("--algos", nargs="+", default=list(ALGOS), choices=ALGOS, help="learners (default: all)")
    parser.add_argument("--episodes", type=int, default=None, help="greedy evaluation episodes per seed (default 100; --quick 10)")
    parser.add_argument("--out", type=Path, default=RESULTS, help=f"folder of the JSON and markdown files (default {RESULTS})")
    parser.add_argument("--report-only", action="store_true", help="rewrite the markdown from the JSON, train nothing")
    parser.add_argument("--policies", type=Path, default=None, metavar="DIR",
                        help="also write each cell this invocation trains into DIR/<row>_<algo>/ (slashes as '_'): its "
                             "policy_seed{i}.json files (learners that have one; for nsac rules/eval/prune) and "
                             "curves.csv/png (default: none)")
    add_any_code_flag(parser)
    args = parser.parse_args(argv)
    env_ids = args.envs or list(QUICK_ENVS if args.quick else BUDGETS)
    unknown = [e for e in env_ids if e not in BUDGETS]
    if unknown:
        print(f"table1.py: --envs: unknown {unknown}; valid: {', '.join(BUDGETS)}", file=sys.stderr)
        return 2
    seeds = args.seeds or (2 if args.quick else 10)
    episodes = args.episodes or (10 if args.quick else 100)
    short_ids = register_short_hvac(QUICK_HVAC_DAYS) if args.quick else {}
    store = Store(args.out / ("table1_quick.json" if args.quick else "table1.json"), args.any_code)
    optimal_values(store, [e for e in env_ids if not args.quick or e == "Blackjack-v1"])
    batches = Store(args.out / "robustness.json", args.any_code)  # benchmarks/robustness.py's batches, reused where one is the same run
    started = time.perf_counter()
    for env_id in [] if args.report_only else env_ids:
        run_id = short_ids.get(env_id, env_id)
        env_budget = (QUICK_HVAC_STEPS if env_id.startswith("HVAC") else QUICK_STEPS) if args.quick else BUDGETS[env_id]
        cell_episodes = episodes if not env_id.startswith("HVAC") or args.quick else 5
        for algo in args.algos:
            budget = algo_budget(algo, env_id, env_budget)
            key = f"{run_id}|{algo}"
            env, overrides = ROW_CONFIGS.get(run_id, (run_id, {}))
            config = make_config(algo, env, budget, **overrides)
            settings = cell_settings(seeds, budget, cell_episodes, config)
            if store.get(key, settings):
                print(f"[{key}] done already, skipped", flush=True)
                continue
            reusable = not args.quick and algo == "nsac"
            record = batches.reusable(batch_settings(seeds, 0, cell_episodes, config)) if reusable else None
            if record:
                print(f"[{key}] the same run is {record['reused_from']}: reused", flush=True)
            else:
                files = args.policies / f"{run_id}_{algo}".replace("/", "_") if args.policies else None
                if files:
                    files.mkdir(parents=True, exist_ok=True)
                record = run_cell(algo, config, seeds, cell_episodes, lambda m, k=key: print(f"[{k}] {m}", flush=True),
                                  exact_blackjack=env_id == "Blackjack-v1", out=files,
                                  checkpoints=store.checkpoint_dir(key, settings))
            store.put(key, settings, record)
            print(f"[{key}] {fmt(record['return_mean'], record['return_std'], 3)} in {record['wall_seconds']:.0f} s", flush=True)
    store.meta(jax_version=jax.__version__, devices=[str(d) for d in jax.local_devices()])
    # the report covers every cell in the file, not only this invocation's
    all_envs = QUICK_ENVS if args.quick else tuple(BUDGETS)
    done = {key.split("|")[0] for key in store.data["cells"]}
    report_envs = [e for e in all_envs if short_ids.get(e, e) in done]
    report_algos = [a for a in ALGOS if any(key.endswith(f"|{a}") for key in store.data["cells"])]
    text = markdown(store, report_envs, report_algos, args.quick, short_ids,
                    [] if args.quick else real_energyplus_lines(args.out))
    write_text_atomic(args.out / ("table1_quick.md" if args.quick else "table1.md"), text)
    print(text)
    print(f"this invocation: {(time.perf_counter() - started) / 60:.1f} min", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
