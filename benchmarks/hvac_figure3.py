"""Figure 3 of the NSAC paper for our HVAC policies: when each rule fires over a simulated winter
week and a summer week, next to the temperatures and setpoints; with each policy's size.

    .venv/bin/python benchmarks/hvac_figure3.py --env HVAC-5Zone-v0 --policies P1.json [P2.json ...] \\
        [--out benchmarks/results/hvac_figure3]

For each policy: one greedy simulated year in ``--env`` (seed 0), the week from 8 January and the
week from 8 July plotted (``nsac_jax.policies.plots.hvac_week_plot``) into
``OUT/<policy stem>_winter.png`` and ``_summer.png``; ``OUT/figure3.json`` records each policy's
yearly return, its canonical complexity (``RulePolicy.complexity()``) and its rules as
``nsac rules`` prints them. Rerunning skips policies already recorded (resumable). Two policies
(of any env, this run's or recorded) whose files share a stem would write the same plots: that,
an unknown env or an unreadable policy is refused before anything runs (exit status 2). No target:
the figure is for reading the policies.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import numpy as np

import envs
from nsac_jax.core.rules import greedy_actions
from nsac_jax.policies import plots
from nsac_jax.policies.policy import RulePolicy
from nsac_jax.util.files import write_json_atomic

ROOT = Path(__file__).resolve().parents[1]
WEEK = 7 * 96  # 15-minute steps


def greedy_year(policy: RulePolicy, env_id: str, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(observations [T, d], rewards [T]) of one greedy episode of ``policy`` in ``env_id``."""
    env, params = envs.make(env_id)
    ensemble = policy.ensemble

    @jax.jit
    def run(key):
        obs, state = env.reset(key, params)

        def body(carry, k):
            obs, state = carry
            next_obs, state, reward, _, _ = env.step_env(k, state, greedy_actions(ensemble, obs[None])[0], params)
            return (next_obs, state), (obs, reward)

        return jax.lax.scan(body, (obs, state), jax.random.split(key, params.max_steps_in_episode))[1]

    obs, rewards = run(jax.random.key(seed))
    return np.asarray(obs), np.asarray(rewards)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="HVAC-5Zone-v0")
    parser.add_argument("--policies", nargs="+", type=Path, required=True)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks/results/hvac_figure3")
    args = parser.parse_args()
    if not envs.is_known(args.env):
        parser.error(f"--env: {envs.unknown_message(args.env)}")
    record_path = args.out / "figure3.json"
    record = json.loads(record_path.read_text()) if record_path.exists() else {}
    plotted = {Path(key.split(":", 1)[1]).stem: key for key in record}   # each plot file's policy
    todo = {}
    for path in args.policies:
        key = f"{args.env}:{path}"
        if plotted.setdefault(path.stem, key) != key:
            parser.error(f"--policies: {key} and {plotted[path.stem]} would both be plotted as "
                         f"{args.out / path.stem}_winter.png; give one a file name of its own")
        if key not in record:
            try:
                todo[key] = (path, RulePolicy.load(path))
            except (OSError, ValueError, KeyError, TypeError) as e:
                parser.error(f"--policies: {path}: {e}")
    for key, (path, policy) in todo.items():
        obs, rewards = greedy_year(policy, args.env)
        for season, start in (("winter", 7 * 96), ("summer", 188 * 96)):   # 8 January, 8 July
            plots.hvac_week_plot(policy, obs[start:start + WEEK], args.out / f"{path.stem}_{season}.png",
                                 title=f"{path.name}: {season} week in {args.env}")
        record[key] = {"yearly_return": float(rewards.sum()), "complexity": policy.complexity(),
                       "rules": policy.rules_text()}
        write_json_atomic(record_path, record)
        print(key, json.dumps(record[key]["complexity"]), f"return {rewards.sum():.1f}", flush=True)


if __name__ == "__main__":
    main()
