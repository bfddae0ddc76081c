"""Rule count per env: NSAC trained with fewer rules and conditions, per-action and shared basis.

For each env and each setting (``--basis`` per_action / shared, ``--rules`` K, ``--conditions``
C) trains ``--seeds`` seeds (vmapped) for ``--steps`` env steps per seed (default: the env's
preset budget) and records the greedy return (``--episodes`` greedy episodes per seed; Blackjack:
the exact expected return of the greedy policy) and the parameters of each seed's canonical form
(one per threshold, a shared rule's counted once, plus one per nonzero weight). Cells go to
``benchmarks/results/rule_count.json`` (resumable: a cell with the same settings is not rerun);
``benchmarks/results/rule_count.md`` lists them and, per env, the smallest setting whose mean
return meets the target. Targets (compact-policy issue): return CartPole >= 495, Acrobot >= -85,
MountainCar >= -115, Blackjack within 0.01 of the optimum -0.0431; parameters CartPole <= 25
(moonshot <= 12), Acrobot <= 50, MountainCar <= 40, Blackjack <= 30, 10 seeds each.

    python benchmarks/rule_count.py --env CartPole-v1 --basis per_action shared --rules 2 4 6 \\
        [--conditions 2 3] [--seeds 4] [--steps 250000] [--episodes 20]
"""

from __future__ import annotations

import argparse
import functools
import json
from pathlib import Path

import numpy as np

from benchmarks.bench_common import Store, add_any_code_flag, make_config, run_cell
from nsac_jax.learning.config import NSACConfig
from nsac_jax.util.files import write_text_atomic

RESULTS = Path(__file__).parent / "results"
STORE = RESULTS / "rule_count.json"
BLACKJACK_OPTIMUM = -0.04311310541347685  # envs.blackjack.optimal_policy_value (tabular.json)
RETURN_TARGETS = {"CartPole-v1": 495.0, "Acrobot-v1": -85.0, "MountainCar-v0": -115.0,
                  "Blackjack-v1": BLACKJACK_OPTIMUM - 0.01}
PARAMETER_TARGETS = {"CartPole-v1": 25, "Acrobot-v1": 50, "MountainCar-v0": 40, "Blackjack-v1": 30}
HVAC_ENVS = ("HVAC-1Zone-v0", "HVAC-5Zone-v0")


@functools.cache
def return_target(env: str) -> float:
    """The greedy return a cell of ``env`` must reach: :data:`RETURN_TARGETS`, or for an HVAC
    surrogate the mean of Table 1's NSAC cell (no worse than the paper-default policy; read once
    per process)."""
    if env in RETURN_TARGETS:
        return RETURN_TARGETS[env]
    cell = json.loads((RESULTS / "table1.json").read_text())["cells"].get(f"{env}|nsac")
    if cell is None:
        raise SystemExit(f"rule_count.py: no NSAC cell of {env} in table1.json to take the return target from")
    return cell["return_mean"]


def cell_key(env: str, basis: str, rules: int, conditions: int, steps: int, seeds: int) -> str:
    return f"{env}/{basis}/K{rules}/C{conditions}/{steps}steps/{seeds}seeds"


def report(cells: dict) -> str:
    """The table of every cell and, per env, the smallest cell meeting the return target."""
    lines = ["# Rule count per env (benchmarks/rule_count.py)", "",
             "Mean over seeds; parameters of the canonical form. Machine shared with other jobs: times are not from a quiet machine.", "",
             "| env | basis | K | C | steps/seed | seeds | greedy return | seeds >= target | parameters | target return | met |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    ordered = sorted(cells.values(), key=lambda c: (c["env"], c["config"]["rule_basis"], c["config"]["num_rules"],
                                                    c["config"]["max_conditions"], c["env_steps_per_seed"]))
    for c in ordered:
        target = return_target(c["env"])
        hits = sum(r >= target for r in c["return_per_seed"])
        lines.append(f"| {c['env']} | {c['config']['rule_basis']} | {c['config']['num_rules']} | {c['config']['max_conditions']} | "
                     f"{c['env_steps_per_seed']:,} | {c['seeds']} | {c['return_mean']:.4g} ± {c['return_std']:.3g} | {hits}/{c['seeds']} | "
                     f"{c['parameters_mean']:.1f} | {target:.4g} | {'yes' if c['return_mean'] >= target else 'no'} |")
    lines += ["", "## Smallest setting meeting the return target (mean over seeds)", "",
              "| env | basis | K | C | seeds | greedy return | parameters | parameter target |", "|---|---|---|---|---|---|---|---|"]
    for env in sorted({c["env"] for c in ordered}):
        met = [c for c in ordered if c["env"] == env and c["return_mean"] >= return_target(env)]
        size_target = f"<= {PARAMETER_TARGETS[env]}" if env in PARAMETER_TARGETS else "—"
        if not met:
            lines.append(f"| {env} | none of the cells tried | | | | | | {size_target} |")
            continue
        c = min(met, key=lambda c: c["parameters_mean"])
        lines.append(f"| {env} | {c['config']['rule_basis']} | {c['config']['num_rules']} | {c['config']['max_conditions']} | "
                     f"{c['seeds']} | {c['return_mean']:.4g} | {c['parameters_mean']:.1f} | {size_target} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", required=True, choices=sorted(RETURN_TARGETS) + list(HVAC_ENVS))
    ap.add_argument("--basis", nargs="+", default=["per_action"], choices=["per_action", "shared"])
    ap.add_argument("--rules", nargs="+", type=int, default=[1, 2, 3, 4, 6, 8, 12])
    ap.add_argument("--conditions", nargs="+", type=int, default=[3])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--steps", type=int, default=None, help="env steps per seed (default: the env's preset)")
    ap.add_argument("--episodes", type=int, default=20, help="greedy episodes per seed (not Blackjack)")
    add_any_code_flag(ap)
    args = ap.parse_args()
    store = Store(STORE, args.any_code)
    steps = args.steps or NSACConfig(env=args.env).total_steps
    for conditions in args.conditions:
        for rules in args.rules:
            for basis in args.basis:
                config = make_config("nsac", args.env, steps, num_rules=rules, max_conditions=conditions, rule_basis=basis)
                key = cell_key(args.env, basis, rules, conditions, config.total_steps, args.seeds)
                settings = {"config": config.to_dict(), "seeds": args.seeds, "episodes": args.episodes}
                if store.get(key, settings) is None:
                    record = run_cell("nsac", config, args.seeds, args.episodes, lambda m: None,
                                      exact_blackjack=args.env == "Blackjack-v1",
                                      checkpoints=store.checkpoint_dir(key, settings))
                    store.put(key, settings, record)
                c = store.get(key, settings)
                print(f"{key}: return {c['return_mean']:.4g} ± {c['return_std']:.3g} (per seed "
                      f"{np.round(c['return_per_seed'], 4).tolist()}), parameters {c['parameters_mean']:.1f}, "
                      f"train {c['train_seconds']:.0f} s", flush=True)
    write_text_atomic(RESULTS / "rule_count.md", report(Store(STORE).data["cells"]))


if __name__ == "__main__":
    main()
