"""Raw env throughput: steps/s of Blackjack-v1 and Postman-v0 next to gymnax CartPole-v1.

Each environment runs ``--num-envs`` copies (default 1,024) under ``vmap`` inside one jitted
``lax.scan`` of ``--steps`` steps with uniformly random actions (gymnax auto-reset included).
The scan is compiled and run once first; the figure is the best of ``--repeats`` timed runs.
Prints a table and writes ``benchmarks/results/env_throughput.json``.

    .venv/bin/python benchmarks/env_throughput.py [--num-envs 1024] [--steps 1000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import platform
import time

import jax
import jax.numpy as jnp

import envs

ENV_IDS = ("Blackjack-v1", "Postman-v0", "CartPole-v1")
RESULTS = pathlib.Path(__file__).parent / "results" / "env_throughput.json"


def make_rollout(env_id: str, num_envs: int, num_steps: int):
    """Jitted ``rollout(key) -> total reward ()`` over ``num_envs`` envs for ``num_steps`` steps."""
    env, params = envs.make(env_id)
    num_actions = env.action_space(params).n

    def rollout(key):
        key_reset, key_scan = jax.random.split(key)
        _, states = jax.vmap(env.reset, in_axes=(0, None))(
            jax.random.split(key_reset, num_envs), params
        )

        def step(carry, key):
            states, total = carry
            key_action, key_step = jax.random.split(key)
            actions = jax.random.randint(key_action, (num_envs,), 0, num_actions)
            _, states, reward, *_ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                jax.random.split(key_step, num_envs), states, actions, params
            )
            return (states, total + jnp.sum(reward)), None

        (_, total), _ = jax.lax.scan(
            step, (states, jnp.float32(0.0)), jax.random.split(key_scan, num_steps)
        )
        return total

    return jax.jit(rollout)


def measure(env_id: str, num_envs: int, num_steps: int, repeats: int) -> dict:
    """Compile time and best steps/s of one environment."""
    rollout = make_rollout(env_id, num_envs, num_steps)
    start = time.perf_counter()
    rollout(jax.random.key(0)).block_until_ready()
    compile_seconds = time.perf_counter() - start
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        rollout(jax.random.key(i + 1)).block_until_ready()
        times.append(time.perf_counter() - start)
    return {
        "env": env_id,
        "num_envs": num_envs,
        "steps_per_run": num_envs * num_steps,
        "compile_and_first_run_seconds": round(compile_seconds, 3),
        "run_seconds": [round(t, 4) for t in times],
        "steps_per_second": round(num_envs * num_steps / min(times)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, default=1024, help="parallel envs (default 1024)")
    parser.add_argument("--steps", type=int, default=1000, help="scan length (default 1000)")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs, best kept (default 3)")
    parser.add_argument(
        "--out", type=pathlib.Path, default=RESULTS, help=f"JSON file (default {RESULTS})"
    )
    args = parser.parse_args()

    rows = [measure(env_id, args.num_envs, args.steps, args.repeats) for env_id in ENV_IDS]
    print(f"{'env':<14} {'steps/s':>12} {'vs CartPole':>12} {'compile+1st s':>14}")
    cartpole = rows[-1]["steps_per_second"]
    for row in rows:
        ratio = row["steps_per_second"] / cartpole
        print(
            f"{row['env']:<14} {row['steps_per_second']:>12,} {ratio:>11.2f}x"
            f" {row['compile_and_first_run_seconds']:>14.2f}"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(
            {
                "jax_version": jax.__version__,
                "devices": [str(d) for d in jax.devices()],
                "machine": platform.machine(),
                "results": rows,
            },
            indent=2,
        )
        + "\n"
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
