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
an unknown or host-bound env, and a policy that cannot be read or is not for ``--env`` are
refused before anything runs (exit status 2). Policies are recorded by their path relative to the
repository (absolute outside it). No target:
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
from nsac_jax.running.runner import checked_spec
from nsac_jax.util.errors import UsageError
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


def record_path_of(path: Path) -> str:
    """How ``figure3.json`` names a policy file: relative to the repository where it lies inside
    it, else absolute (so one file given as a relative or an absolute path is one record)."""
    resolved = path.resolve()
    return str(resolved.relative_to(ROOT)) if resolved.is_relative_to(ROOT) else str(resolved)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="HVAC-5Zone-v0")
    parser.add_argument("--policies", nargs="+", type=Path, required=True)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks/results/hvac_figure3")
    args = parser.parse_args()
    if not envs.is_known(args.env):
        parser.error(f"--env: {envs.unknown_message(args.env)}")
    if envs.spec(args.env).host_bound:
        parser.error(f"--env: {args.env} steps through a host callback; give a surrogate (jittable) env")
    record_path = args.out / "figure3.json"
    record = json.loads(record_path.read_text()) if record_path.exists() else {}
    plotted = {Path(key.split(":", 1)[1]).stem: key for key in record}   # each plot file's policy
    todo = {}
    for path in args.policies:
        key = f"{args.env}:{record_path_of(path)}"
        if key in record or key in todo:
            continue
        if plotted.setdefault(path.stem, key) != key:
            parser.error(f"--policies: {key} would overwrite the plots of {plotted[path.stem]} "
                         f"({args.out / path.stem}_winter.png); give one a file name of its own")
        try:
            policy = RulePolicy.load(path)
            checked_spec(policy, args.env)
        except (ValueError, UsageError) as e:
            parser.error(f"--policies: {path}: {e}")
        todo[key] = (path, policy)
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
