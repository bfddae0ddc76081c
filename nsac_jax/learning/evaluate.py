"""Policy evaluation: the return of one episode in each of ``M`` parallel environments.

Shared by NSAC and every baseline: a greedy policy is ``greedy(obs [M, d], mask [M, A]) -> actions
[M]``, a stochastic one ``sample(key, obs [M, d], mask [M, A]) -> actions [M]``; ``mask`` the legal
actions (all True unless ``masked``, see :mod:`nsac_jax.learning.rollout`).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from nsac_jax.learning.rollout import EnvRunner, env_step, reset_runner


def episode_limit(env_params, default: int = 1000) -> int:
    """The env's own step limit (``max_steps_in_episode``), else ``default``."""
    limit = getattr(env_params, "max_steps_in_episode", None)
    return int(limit) if limit is not None else default


def evaluate(
    key: jax.Array,
    env,
    env_params,
    greedy: Callable[[jax.Array, jax.Array], jax.Array],
    num_episodes: int,
    max_steps: int,
    masked: bool = False,
    sample: Callable[[jax.Array, jax.Array, jax.Array], jax.Array] | None = None,
    enabled: jax.Array | bool = True,
) -> jax.Array:
    """Undiscounted return of the first episode of ``num_episodes`` envs, each run until it ends
    (or for ``max_steps`` steps); ``masked`` hands the policy the env's action masks. With
    ``sample`` the actions are drawn from it (a key per step) instead of taken from ``greedy``;
    the envs see the same keys either way. The loop stops once every episode has ended, and
    takes no step where ``enabled`` (a bool scalar) is false, which then returns zeros: under
    ``vmap`` a batch of false flags costs no steps, where ``lax.cond`` would run both branches.
    -> [num_episodes]."""
    reset_key, key = jax.random.split(key)
    runner = reset_runner(reset_key, env, env_params, num_episodes, masked)
    step_keys = jax.random.split(key, max_steps)

    def act(step_key, obs, mask):
        if sample is None:
            return greedy(obs, mask)
        return sample(jax.random.fold_in(step_key, 1), obs, mask)

    def running(carry):
        t, _, _, active = carry
        return (t < max_steps) & jnp.any(active) & enabled

    def step(carry):
        t, runner, total, active = carry
        step_key = step_keys[t]
        runner, reward, _, done, *_ = env_step(step_key, env, env_params, runner, act(step_key, runner.obs, runner.mask))
        return t + 1, runner, total + jnp.where(active, reward, 0.0), active & ~done

    init = (jnp.zeros((), jnp.int32), runner, jnp.zeros(num_episodes, jnp.float32), jnp.ones(num_episodes, bool))
    return jax.lax.while_loop(running, step, init)[2]


def evaluate_host_policy(key, env, env_params, act, num_episodes: int, max_steps: int, masked: bool = False):
    """``evaluate`` for a policy that runs on the host (numpy ``act(obs [M, d], mask [M, A]) -> [M]``):
    one jitted env step per time step, the policy called in between. -> [num_episodes] numpy."""
    import numpy as np

    reset_key, key = jax.random.split(key)
    runner = reset_runner(reset_key, env, env_params, num_episodes, masked)

    @jax.jit
    def step(step_key, runner: EnvRunner, action):
        runner, reward, _, done, *_ = env_step(step_key, env, env_params, runner, action)
        return runner, reward, done

    total = np.zeros(num_episodes)
    active = np.ones(num_episodes, bool)
    for step_key in jax.random.split(key, max_steps):
        action = jnp.asarray(np.asarray(act(np.asarray(runner.obs), np.asarray(runner.mask))), jnp.int32)
        runner, reward, done = step(step_key, runner, action)
        total += np.where(active, np.asarray(reward), 0.0)
        active &= ~np.asarray(done)
        if not active.any():
            break
    return total
