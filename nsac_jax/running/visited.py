"""States visited by a rule policy in its (jittable) environment: the sample that threshold
rounding and the marginalised plots use as "the training distribution"."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from nsac_jax.core import rules as rules_lib
from nsac_jax.learning.rollout import collect, reset_runner
from nsac_jax.util.seeds import seed_key


def visited_states(policy, env_id: str | None = None, num_states: int = 2000, num_envs: int = 8,
                   seed: int = 0, greedy: bool = False) -> np.ndarray:
    """``num_states`` observations [num_states, d] (float32) of ``num_envs`` parallel episodes
    run with auto-reset, actions sampled from the softmax policy as in training (``greedy``: the
    arg-max). ``env_id`` defaults to the policy's env."""
    import envs

    env, env_params = envs.make(env_id or policy.env)
    steps = math.ceil(num_states / num_envs)
    ensemble = policy.ensemble
    masked = policy.action_mask and envs.spec(env_id or policy.env).has_action_mask

    def act(key: jax.Array, obs: jax.Array, mask: jax.Array):
        log_probs = rules_lib.log_probs(ensemble, obs, mask)
        action = jnp.argmax(log_probs, axis=-1) if greedy else jax.random.categorical(key, log_probs, axis=-1)
        return action.astype(jnp.int32), log_probs

    @jax.jit
    def run(key: jax.Array) -> jax.Array:
        reset_key, run_key = jax.random.split(key)
        runner = reset_runner(reset_key, env, env_params, num_envs, masked)
        _, transitions = collect(run_key, env, env_params, runner, act, steps)
        return transitions.obs.reshape(-1, transitions.obs.shape[-1])  # [steps * E, d]

    states = np.asarray(run(seed_key(seed)), np.float32)[:num_states]
    if states.shape[1] != len(policy.feature_names):
        raise ValueError(f"env {env_id or policy.env!r} has {states.shape[1]} features, the policy {len(policy.feature_names)}")
    return states


def load_states(path, num_features: int) -> np.ndarray:
    """A state sample [N, d] from ``.npy`` (an [N, d] array) or ``.csv`` (one state a line,
    optionally after a header line of feature names). Raises ValueError naming the problem."""
    try:
        if str(path).endswith(".npy"):
            x = np.load(path, allow_pickle=False)
        else:
            with open(path, encoding="utf-8") as f:
                lines = [line for line in f.read().splitlines() if line.strip()]
            if lines and any(c.isalpha() and c not in "eE" for c in lines[0].replace("nan", "").replace("inf", "")):
                lines = lines[1:]
            x = np.array([[float(v) for v in line.split(",")] for line in lines])
    except OSError as e:
        raise ValueError(f"cannot read {path}: {e.strerror}") from None
    except ValueError as e:
        raise ValueError(f"{path} is not a table of numbers ({e})") from None
    x = np.asarray(x, np.float64)
    if x.ndim != 2 or x.shape[1] != num_features or len(x) == 0:
        raise ValueError(f"{path}: expected [N, {num_features}] states with N >= 1, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{path}: contains non-finite values")
    return x.astype(np.float32)
