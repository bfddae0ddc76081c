"""Pruning benchmark: ``nsac prune`` on the saved 10-seed policies, down to each env's return target.

Target (compact-policy issue): greedy return still meeting the env's target (CartPole >= 495,
Acrobot >= -85, MountainCar >= -115) with parameters CartPole <= 25 (moonshot <= 12), Acrobot
<= 50, MountainCar <= 40; Blackjack within 0.01 of the optimum with <= 30; HVAC-5Zone-v0 at the
HVAC issue's return target, the RBC's -8,630 in Table 1 (every 5-zone seed is below it, so each is
pruned with its own return as the bound), HVAC-1Zone-v0 at the compact-policy issue's "no worse
than the current NSAC cell", Table 1's -3,471.6 (with the HVAC issue's -3,224, which no 1-zone
seed reaches either, seed 0 kept all 471 parameters: every removal lowered its return a little);
no size of their own (the compact-policy issue asks for a mean below 40 over every Table 1 env).
For every
``policy_seed*.json`` of ``--policies`` (default ``benchmarks/results/classic_control/<env>/``) it
prunes with ``--max-drop`` = (the policy's return - the target), so the bound is the target (a
policy already below it is pruned with drop 0), on ``--episodes`` episodes of seed 0, then
measures the pruned policy on ``--holdout`` fresh episodes (seed 1; default 1,000: Acrobot's greedy
returns have a std of 18-30 per episode, so 100 episodes' mean is good to about +-2-3, more than the
policies' margin over the target), because pruning selects on
the seed-0 episodes (HVAC: 1 one-year episode to prune on, 5 held out, by default). ``--validation N``
adds ``nsac prune --validation-episodes N`` on episodes of seed 2: the pruned policy also loses at most
the same drop there (early stopping along the removals; recorded per seed). On Blackjack every
return is the exact expected return (``nsac prune`` measures it so), and the held-out columns repeat
it. ``--max-block`` and ``--candidates`` are ``nsac prune``'s (several rules per measurement; rules
tried one at a time before a seed stops). Writes
``benchmarks/results/prune/<env>.json`` (per seed) and ``<env>.md``, and the pruned policies
``<env>/policy_seed*.json`` (with ``--tag T``: ``<env>@T.json``, ``<env>@T.md`` and ``<env>@T/``, so a
second batch of policies, e.g. of another training variant, is kept beside the first). Rerunning
skips a stored seed only when it pruned the same policy file (path and SHA-256 of its content, so
a retrained policy saved to the same path is pruned again; rows stored before the hash was
recorded count as another file) with the same ``--max-block``, ``--candidates``, ``--validation``,
``--episodes`` and ``--holdout`` (rows stored before the last two were recorded are pruned again); rows
of another ``--policies`` folder are dropped. ``--target`` prunes down to another return bound
(e.g. an HVAC batch of policies far above the env's target, down to the Table 1 NSAC cell, the
compact-policy issue's bound), recorded per seed; a stored seed of another bound is pruned again.

    .venv/bin/python benchmarks/prune.py [--env CartPole-v1] [--episodes 100] [--holdout 1000] [--max-seeds N]
    .venv/bin/python benchmarks/prune.py --env Blackjack-v1 --policies benchmarks/results/policies/Blackjack-v1
    .venv/bin/python benchmarks/prune.py --env HVAC-5Zone-v0 --max-block 32 \
        --policies benchmarks/results/robustness/baseline/HVAC-5Zone-v0/seed0
    .venv/bin/python benchmarks/prune.py --env HVAC-5Zone-v0 --max-block 32 --tag rbc_start \
        --policies benchmarks/results/robustness/rbc_start@35040/HVAC-5Zone-v0/seed0
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import numpy as np

import envs
from benchmarks.bench_common import repo_relative
from envs import blackjack
from nsac_jax.policies.policy import RulePolicy
from nsac_jax.running.prune import prune_policy
from nsac_jax.running.runner import policy_return
from nsac_jax.util.files import file_sha256, write_json_atomic, write_text_atomic

RESULTS = Path(__file__).parent / "results"
BLACKJACK_OPTIMUM = blackjack.optimal_policy_value(envs.make("Blackjack-v1")[1])[0]
TARGETS = {"CartPole-v1": (495.0, 25), "Acrobot-v1": (-85.0, 50), "MountainCar-v0": (-115.0, 40),
           "Blackjack-v1": (BLACKJACK_OPTIMUM - 0.01, 30), "HVAC-1Zone-v0": (-3471.6, None),
           "HVAC-5Zone-v0": (-8630.0, None)}
# greedy episodes to prune on and held out, where 100 would be too slow (HVAC: a simulated year each)
EPISODES = {"HVAC-1Zone-v0": (1, 5), "HVAC-5Zone-v0": (1, 5)}
VALIDATION_SEED = 2  # --validation episodes: neither the pruning episodes' seed (0) nor the held-out ones' (1)


def batch_name(env: str, tag: str = "") -> str:
    """The file stem of one batch of pruned policies: ``<env>``, or ``<env>@<tag>`` (``--tag``)."""
    return env + (f"@{tag}" if tag else "")


def batch_stores(folder: Path, env: str) -> list[tuple[str, Path]]:
    """Every batch of ``env`` stored in ``folder`` as ``(tag, path)``, the untagged one ("") first."""
    untagged = [("", path) for path in [folder / f"{batch_name(env)}.json"] if path.exists()]
    return untagged + [(path.stem.partition("@")[2], path) for path in sorted(folder.glob(f"{env}@*.json"))]


def prune_seed(path: Path, env: str, episodes: int, holdout: int, out: Path, max_block: int, target: float,
               candidates: int = 3, validation: int = 0) -> dict:
    """Prune one policy file down to the return ``target`` (with ``validation`` episodes of seed
    ``VALIDATION_SEED``: ``nsac prune --validation-episodes``)."""
    policy = RulePolicy.load(path)
    before = policy_return(policy, env, episodes, 0)
    drop = max(0.0, before - target)
    result = prune_policy(policy, env, max_drop=drop, episodes=episodes, max_block=max_block,
                          candidates=candidates, validation_episodes=validation, validation_seed=VALIDATION_SEED)
    result.policy.save(out)
    return {"policy": repo_relative(path), "policy_sha256": file_sha256(path),
            "parameters_before": policy.complexity()["parameters"],
            "parameters_after": result.policy.complexity()["parameters"], "return_before": before,
            "return_after": result.return_mean, "bound": result.bound,
            "holdout_before": policy_return(policy, env, holdout, 1),
            "holdout_after": policy_return(result.policy, env, holdout, 1),
            "removed": sum(len(step.removed) for step in result.steps), "measurements_kept": len(result.steps),
            "max_block": max_block, "target": target, "candidates": candidates, "validation": validation,
            "episodes": episodes, "holdout": holdout,
            "validation_before": result.validation_original,
            "validation_after": result.validation_return}


def table(env: str, rows: dict, episodes: int, holdout: int, target: float) -> str:
    size = TARGETS[env][1]
    exact = envs.spec(env).has_exact_return
    d = 4 if exact else 2  # decimals of a return
    how = "the exact expected return" if exact else f"{episodes} greedy episodes of seed 0, held out: {holdout} of seed 1"
    validation = {r.get("validation", 0) for r in rows.values()}
    if validation != {0}:
        how += f"; validation episodes of seed {VALIDATION_SEED}: {', '.join(map(str, sorted(validation)))}"
    lines = [f"# nsac prune on {env} (bound = target {target:.{d}f}; returns: {how})", "",
             "| seed | parameters before | after | return before | after | held-out before | after |", "|---|---|---|---|---|---|---|"]
    for seed, r in sorted(rows.items(), key=lambda kv: int(kv[0])):
        lines.append(f"| {seed} | {r['parameters_before']} | {r['parameters_after']} | {r['return_before']:.{d}f} | "
                     f"{r['return_after']:.{d}f} | {r['holdout_before']:.{d}f} | {r['holdout_after']:.{d}f} |")
    mean = {k: np.mean([r[k] for r in rows.values()]) for k in ("parameters_before", "parameters_after", "return_before",
                                                                  "return_after", "holdout_before", "holdout_after")}
    lines.append(f"| **mean** | {mean['parameters_before']:.1f} | {mean['parameters_after']:.1f} | {mean['return_before']:.{d}f} | "
                 f"{mean['return_after']:.{d}f} | {mean['holdout_before']:.{d}f} | {mean['holdout_after']:.{d}f} |")
    met = [r for r in rows.values() if r["holdout_after"] >= target]
    lines += ["", f"Target: {f'<= {size} parameters' if size else 'no size of its own'} at return >= {target:.{d}f}. "
              f"Pruned seeds meeting the return on the held-out "
              f"episodes: {len(met)} of {len(rows)}."]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="CartPole-v1", choices=sorted(TARGETS))
    ap.add_argument("--episodes", type=int, default=None, help="episodes to prune on (default 100; HVAC 1)")
    ap.add_argument("--holdout", type=int, default=None, help="held-out episodes (default 1000; HVAC 5)")
    ap.add_argument("--max-block", type=int, default=1, help="most rules removed per measurement (nsac prune --max-block)")
    ap.add_argument("--candidates", type=int, default=3, help="rules tried before a seed stops (nsac prune --candidates)")
    ap.add_argument("--validation", type=int, default=0,
                    help=f"validation episodes of seed {VALIDATION_SEED} (nsac prune --validation-episodes): the pruned "
                         "policy also loses at most the allowed drop there; 0: off")
    ap.add_argument("--max-seeds", type=int, default=None, help="prune only the first N saved policies")
    ap.add_argument("--policies", type=Path, default=None,
                    help="folder of policy_seed*.json (default: benchmarks/results/classic_control/<env>)")
    ap.add_argument("--tag", default="", help="name of this batch of policies: results go to <env>@TAG.{json,md}")
    ap.add_argument("--target", type=float, default=None,
                    help="the return bound to prune down to (default: the env's target, see above)")
    args = ap.parse_args()
    if args.validation < 0:
        ap.exit(2, f"prune.py: --validation: expected an integer >= 0, got {args.validation}\n")
    if args.validation and envs.spec(args.env).has_exact_return:
        ap.exit(2, f"prune.py: --validation: {args.env}'s return is exact; there are no episodes to validate on\n")
    if args.tag and not re.fullmatch(r"[A-Za-z0-9_.-]+", args.tag):
        ap.exit(2, f"prune.py: --tag: letters, digits, '_', '.' and '-' only, got {args.tag!r}\n")
    target = TARGETS[args.env][0] if args.target is None else args.target
    default_episodes, default_holdout = EPISODES.get(args.env, (100, 1000))
    args.episodes, args.holdout = args.episodes or default_episodes, args.holdout or default_holdout
    out = RESULTS / "prune"
    name = batch_name(args.env, args.tag)
    (out / name).mkdir(parents=True, exist_ok=True)
    store = out / f"{name}.json"
    rows = json.loads(store.read_text()) if store.exists() else {}
    source = args.policies or RESULTS / "classic_control" / args.env
    paths = sorted(source.glob("policy_seed*.json"), key=lambda p: int(re.search(r"seed(\d+)", p.name).group(1)))
    if not paths:
        ap.exit(2, f"prune.py: --policies: no policy_seed*.json in {source}\n")
    wanted = {re.search(r"seed(\d+)", path.name).group(1): path for path in paths}
    # a stored seed is reused only if it pruned this very policy file (same path and content) the same
    # way; rows of another --policies folder are dropped, so the table never mixes two batches
    rows = {seed: r for seed, r in rows.items() if seed in wanted and r["policy"] == repo_relative(wanted[seed])
            and r.get("policy_sha256") == file_sha256(wanted[seed])
            and r.get("max_block", 1) == args.max_block and r.get("target", TARGETS[args.env][0]) == target
            and r.get("candidates", 3) == args.candidates and r.get("validation", 0) == args.validation
            and (r.get("episodes"), r.get("holdout")) == (args.episodes, args.holdout)}
    for path in paths[:args.max_seeds]:
        seed = re.search(r"seed(\d+)", path.name).group(1)
        if seed in rows:
            continue
        rows[seed] = prune_seed(path, args.env, args.episodes, args.holdout, out / name / path.name, args.max_block,
                                 target, args.candidates, args.validation)
        r = rows[seed]
        print(f"seed {seed}: {r['parameters_before']} -> {r['parameters_after']} parameters, return "
              f"{r['return_before']:.4f} -> {r['return_after']:.4f} (held out {r['holdout_before']:.4f} -> {r['holdout_after']:.4f})",
              flush=True)
        write_json_atomic(store, rows)
    text = table(args.env, rows, args.episodes, args.holdout, target)
    write_text_atomic(out / f"{name}.md", text)
    print(text)


if __name__ == "__main__":
    main()
