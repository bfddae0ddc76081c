"""Record yearly traces of real Sinergym ``Eplus-5zone-hot-discrete-v1`` for calibration.

Run it with the worker venv's interpreter (it needs sinergym; not nsac_jax or jax)::

    ~/.cache/nsac_jax/sinergym-venv/bin/python envs/data/record_sinergym.py \
        --out envs/data/sinergym_5zone_hot.npz

Policies recorded, each for one full year in a fresh process (one EnergyPlus per process):
``random`` (uniform i.i.d. action every step, seed 0: full 17-variable trace, for calibration)
and ``const0`` .. ``const9`` (zone temperature, HVAC power and reward per step, for the
constant-action yearly returns). Output: one compressed ``.npz`` with keys
``variables`` (17,), ``random_obs`` (T, 17) float32, ``random_obs0`` (17,) float32 (the reset
observation), ``random_actions`` (T,) int8, ``random_rewards`` (T,) float32 and for each k
``const{k}_air_temperature`` (T,) float16, ``const{k}_power`` (T,) float16,
``const{k}_rewards`` (T,) float32; plus ``steps_per_second`` (11,) float32 (one per run).
T = 35,040 steps of 15 minutes.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ENV_ID = "Eplus-5zone-hot-discrete-v1"
POLICIES = ["random"] + [f"const{k}" for k in range(10)]


def _record_one(policy: str, out: Path) -> None:
    """Run one year of ``policy`` in this process and save the raw trace to ``out``."""
    import gymnasium as gym
    import sinergym  # noqa: F401  (registers the Eplus-* ids)

    env = gym.make(ENV_ID)
    rng = np.random.default_rng(0)
    obs0, _ = env.reset(seed=0)
    observations, actions, rewards = [], [], []
    start = time.perf_counter()
    done = False
    while not done:
        action = int(rng.integers(10)) if policy == "random" else int(policy.removeprefix("const"))
        obs, reward, terminated, truncated, _ = env.step(action)
        observations.append(obs)
        actions.append(action)
        rewards.append(reward)
        done = terminated or truncated
    elapsed = time.perf_counter() - start
    variables = list(env.get_wrapper_attr("observation_variables"))
    env.close()
    np.savez(out, variables=np.array(variables), obs0=np.asarray(obs0, np.float32),
             obs=np.asarray(observations, np.float32), actions=np.asarray(actions, np.int8),
             rewards=np.asarray(rewards, np.float32),
             steps_per_second=np.float32(len(actions) / elapsed))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("sinergym_5zone_hot.npz"))
    parser.add_argument("--one", choices=POLICIES, help=argparse.SUPPRESS)
    parser.add_argument("--raw", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        _record_one(args.one, args.raw)
        return
    result: dict[str, np.ndarray] = {}
    speeds = []
    with tempfile.TemporaryDirectory(prefix="nsac_record_") as tmp:
        for policy in POLICIES:
            raw = Path(tmp) / f"{policy}.npz"
            subprocess.run(
                [sys.executable, __file__, "--one", policy, "--raw", str(raw)],
                cwd=tmp, check=True, stdout=subprocess.DEVNULL, env=dict(os.environ),
            )
            data = np.load(raw)
            variables = [str(v) for v in data["variables"]]
            speeds.append(float(data["steps_per_second"]))
            total = float(data["rewards"].sum())
            print(f"{policy}: {len(data['rewards'])} steps, return {total:.1f}, "
                  f"{speeds[-1]:.0f} steps/s", flush=True)
            if policy == "random":
                result.update(variables=np.array(variables), random_obs=data["obs"],
                              random_obs0=data["obs0"], random_actions=data["actions"],
                              random_rewards=data["rewards"])
            else:
                obs = data["obs"]
                result[f"{policy}_air_temperature"] = obs[:, variables.index("air_temperature")].astype(np.float16)
                result[f"{policy}_power"] = obs[:, variables.index("HVAC_electricity_demand_rate")].astype(np.float16)
                result[f"{policy}_rewards"] = data["rewards"]
    result["steps_per_second"] = np.asarray(speeds, np.float32)
    np.savez_compressed(args.out, **result)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.2f} MB)")


if __name__ == "__main__":
    main()
