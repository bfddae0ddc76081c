"""What the baselines share: per-env default tables (RL-Zoo values where the zoo has them), the
config base class, and the trainer skeleton of the protocol in :mod:`nsac_jax.algos`."""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import jax
import jax.numpy as jnp

from nsac_jax.configbase import ConfigBase, EnvTrainer, check_bool, check_env, check_int
from nsac_jax.critic import MLP
from nsac_jax.normalize import RunningStats, inputs_of


def all_finite(*trees) -> jax.Array:
    """True when every leaf of every tree is finite (the ``finite`` metric ``run_training`` checks)."""
    leaves = [leaf for tree in trees for leaf in jax.tree.leaves(tree)]
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in leaves]))


def linear_schedule(start: float, fraction_done: jax.Array, end: float = 0.0) -> jax.Array:
    """``start`` at progress 0 to ``end`` at progress 1 (clipped), as SB3's ``lin_<x>``."""
    return start + (end - start) * jnp.clip(fraction_done, 0.0, 1.0)


@dataclasses.dataclass(frozen=True)
class BaselineConfig(ConfigBase):
    """Base of the baseline configs. Fields left ``None`` take the value for ``env`` from the
    class's ``ZOO`` table, else from its ``DEFAULTS`` (filled in at construction, so ``to_dict``
    and ``config.json`` hold the resolved values); the result is validated at once."""

    ZOO: ClassVar[dict[str, dict[str, Any]]] = {}
    LOCAL: ClassVar[dict[str, dict[str, Any]]] = {}  # our values for envs the zoo does not cover
    DEFAULTS: ClassVar[dict[str, Any]] = {}

    def __post_init__(self):
        tables = (self.LOCAL, self.ZOO) if isinstance(self.env, str) else ()
        preset = {**self.DEFAULTS, **{k: v for t in tables for k, v in t.get(self.env, {}).items()}}
        for f in dataclasses.fields(self):
            if getattr(self, f.name) is None and f.name in preset:
                object.__setattr__(self, f.name, preset[f.name])
        self.validate()

    @property
    def steps_per_update(self) -> int:
        return self.num_envs * self.rollout_steps

    @property
    def num_updates(self) -> int:
        return max(1, self.total_steps // self.steps_per_update)

    def validate(self, spec=None):
        """Raise ``ValueError`` naming the first bad field; returns self. Subclasses extend it."""
        check_env(self.env)
        for name in ("num_envs", "rollout_steps", "total_steps"):
            check_int(name, getattr(self, name), 1)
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
class BaselineTrainer(EnvTrainer):
    """Skeleton of a baseline trainer: subclasses define ``init``, ``update`` and ``greedy``."""

    def run(self, state, num_updates: int):
        """``num_updates`` updates in one scan. -> (state, metrics with [num_updates] leaves)."""
        return jax.lax.scan(self.update, state, None, length=num_updates)

    @property
    def actor(self) -> MLP:
        """Policy network of the actor-critic baselines: obs [N, d] -> logits [N, A]."""
        return MLP(self.config.hidden, out=self.num_actions)

    @property
    def critic(self) -> MLP:
        """Value network of the actor-critic baselines: obs [N, d] -> [N]."""
        return MLP(self.config.hidden)

    def policy_json(self, state) -> dict | None:
        """Neural baselines have no policy file format."""
        return None


def make_train_fn(trainer):
    """``train(key) -> (final state, metrics [U])``: the whole run as one pure function."""

    def train(key: jax.Array):
        return trainer.run(trainer.init(key), trainer.config.num_updates)

    return train
