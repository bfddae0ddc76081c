"""What the baselines share: per-env default tables (RL-Zoo values where the zoo has them), the
config base class, and the skeleton of a neural baseline on the protocol of
:mod:`nsac_jax.learning.protocol`."""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import jax
import jax.numpy as jnp

from nsac_jax.core.rules import masked_logits
from nsac_jax.learning.networks import MLP
from nsac_jax.learning.normalize import RunningStats, inputs_of
from nsac_jax.learning.protocol import Learner
from nsac_jax.util.configfields import ConfigBase, check_action_mask, check_bool, check_env, check_int, env_rows


def all_finite(*trees) -> jax.Array:
    """True when every leaf of every tree is finite (the ``finite`` metric ``run_training`` checks)."""
    leaves = [leaf for tree in trees for leaf in jax.tree.leaves(tree)]
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in leaves]))


def linear_schedule(start: float, fraction_done: jax.Array, end: float = 0.0) -> jax.Array:
    """``start`` at progress 0 to ``end`` at progress 1 (clipped), as SB3's ``lin_<x>``."""
    return start + (end - start) * jnp.clip(fraction_done, 0.0, 1.0)


def epsilon_greedy(key: jax.Array, q_values: jax.Array, mask: jax.Array | None, eps: jax.Array):
    """The arg-max of ``q_values [E, A]`` over legal actions (``mask [E, A]``, None: all legal)
    with probability ``1 - eps``, else a uniform legal action. -> (actions [E], log_probs [E, A])."""
    explore_key, action_key = jax.random.split(key)
    num_envs, num_actions = q_values.shape
    greedy = jnp.argmax(masked_logits(q_values, mask), axis=-1).astype(jnp.int32)
    if mask is None:
        random = jax.random.randint(action_key, (num_envs,), 0, num_actions, jnp.int32)
        uniform = jnp.full(q_values.shape, 1.0 / num_actions)
    else:
        random = jax.random.categorical(action_key, jnp.where(mask, 0.0, -jnp.inf)).astype(jnp.int32)
        uniform = mask / jnp.sum(mask, axis=-1, keepdims=True)
    action = jnp.where(jax.random.uniform(explore_key, (num_envs,)) < eps, random, greedy)
    probs = eps * uniform + (1.0 - eps) * jax.nn.one_hot(greedy, num_actions)
    return action, jnp.log(probs)


def n_step_return(reward: jax.Array, terminated: jax.Array, done: jax.Array, n, gamma):
    """Uncorrected n-step return of replay windows of N transitions ([B, N] leaves), the horizon
    ``n <= N`` (may be traced), cut after the first episode end. -> (sum_{k<m} gamma^k r_k [B], the
    bootstrap weight gamma^m (1 - terminated_{m-1}) [B], the bootstrap step m - 1 [B]: the step
    whose ``next_obs``, pre-reset, bootstraps, so a time-limit end bootstraps and a termination
    does not). Rainbow's and the discrete SAC learners' target."""
    done = done.astype(jnp.float32)
    steps = jnp.arange(reward.shape[1])
    ended_before = jnp.cumsum(done, axis=1) - done  # episode ends strictly before step k
    alive = (ended_before == 0) & (steps[None, :] < n)
    m = jnp.sum(alive, axis=1)
    discounted = jnp.sum(jnp.where(alive, gamma ** steps[None, :] * reward, 0.0), axis=1)
    last = m - 1
    term = jnp.take_along_axis(terminated.astype(jnp.float32), last[:, None], axis=1)[:, 0]
    return discounted, gamma**m * (1.0 - term), last


def at_step(leaf: jax.Array, k: jax.Array) -> jax.Array:
    """Each window's entry at its step ``k``: leaf [B, N, ...], k [B] -> [B, ...]."""
    return jnp.take_along_axis(leaf, k.reshape((-1, 1) + (1,) * (leaf.ndim - 2)), axis=1)[:, 0]


def hard_target(target_params, params, steps_before: jax.Array, steps_after: jax.Array, interval: int):
    """DQN's hard target update: ``params`` once the env-step count passes a multiple of
    ``interval`` during the collection from ``steps_before`` to ``steps_after``, else ``target_params``."""
    sync = steps_after // interval > steps_before // interval
    return jax.tree.map(lambda t, p: jnp.where(sync, p, t), target_params, params)


@dataclasses.dataclass(frozen=True)
class BaselineConfig(ConfigBase):
    """Base of the baseline configs. Fields left ``None`` take the env's value (its registry
    family's row of the class's ``LOCAL`` table, then of its ``ZOO`` table, then the env's own rows
    where a variant has them, each winning over the ones before), else the ``DEFAULTS``: the one
    per-env mechanism of :class:`~nsac_jax.util.configfields.ConfigBase`. ``action_mask`` (envs
    with masks): the policy-gradient baselines mask logits (sb3-contrib's MaskablePPO), the
    value-based ones take the arg-max and the bootstrap over legal actions only."""

    ZOO: ClassVar[dict[str, dict[str, Any]]] = {}
    LOCAL: ClassVar[dict[str, dict[str, Any]]] = {}  # our values for envs the zoo does not cover

    action_mask: bool = False

    @classmethod
    def env_defaults(cls, env: str) -> dict[str, Any]:
        return env_rows(env, cls.LOCAL, cls.ZOO)

    def validate(self, spec=None):
        """Raise ``ValueError`` naming the first bad field; returns self. Subclasses extend it."""
        check_env(self.env)
        for name in ("num_envs", "rollout_steps", "total_steps"):
            check_int(name, getattr(self, name), 1)
        check_action_mask(self.action_mask, spec)
        return self


@dataclasses.dataclass(frozen=True)
class NeuralConfig(BaselineConfig):
    """Base of the neural baselines' configs: ``normalize_obs`` feeds the networks observations
    normalised by running statistics (SB3's VecNormalize on observations, which the zoo uses for
    Acrobot and MountainCar), default on for the HVAC surrogates, whose raw readings span watts
    to months (``LOCAL``)."""

    LOCAL: ClassVar[dict[str, dict[str, Any]]] = {
        "HVAC-1Zone-v0": {"normalize_obs": True}, "HVAC-5Zone-v0": {"normalize_obs": True},
    }

    normalize_obs: bool | None = None  # None: the env's table value, else False (DEFAULTS)

    def validate(self, spec=None):
        super().validate(spec)
        check_bool("normalize_obs", self.normalize_obs)
        return self


def obs_input(config: NeuralConfig, stats: RunningStats):
    """``obs [..., d] -> network input``: normalised by ``stats`` when ``config.normalize_obs``."""
    return inputs_of(config.normalize_obs, stats)


@dataclasses.dataclass(frozen=True)
class BaselineTrainer(Learner):
    """Skeleton of a neural baseline: subclasses define ``init``, ``update`` and ``greedy``."""

    @property
    def actor(self) -> MLP:
        """Policy network of the actor-critic baselines: obs [N, d] -> logits [N, A]."""
        return MLP(self.config.hidden, out=self.num_actions)

    @property
    def critic(self) -> MLP:
        """Value network of the actor-critic baselines: obs [N, d] -> [N]."""
        return MLP(self.config.hidden)
