"""``NSACConfig``: the immutable, eagerly validated configuration of an NSAC training run."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

ADVANTAGES = ("gae", "td0")
SEARCHES = ("greedy", "beam")


@dataclasses.dataclass(frozen=True)
class NSACConfig:
    """Everything that defines a training run (defaults tuned on CartPole-v1; see README).

    Rollouts: ``num_envs`` environments x ``rollout_steps`` steps per update, for
    ``total_steps`` env steps per seed. Advantages: ``advantage`` "gae" (with ``gae_lambda``)
    or "td0" (the paper's TD error), discount ``gamma``, optionally normalised per batch.
    Critic: MLP with ``critic_hidden`` units, Adam at ``critic_lr``, ``critic_epochs`` passes of
    ``critic_minibatches`` minibatches per update. Actor: ``num_rules`` rules per action of at most
    ``max_conditions`` conditions, thresholds at ``num_thresholds`` batch quantiles per feature,
    ``search`` "greedy" or "beam" (``beam_width``), ``newton_steps`` damped Newton steps on the
    actor loss with L2 penalty ``actor_reg`` and KL penalty ``kl_coef`` to the rollout policy (the
    trust region), entropy bonus ``entropy_coef``, ``replacement`` of the weakest rule once full.
    ``warm_start_steps`` env steps of neural A2C (MLP actor, lr ``warm_start_lr``) first.
    """

    env: str = "CartPole-v1"
    num_rules: int = 12
    max_conditions: int = 3
    num_envs: int = 8
    rollout_steps: int = 64
    total_steps: int = 500_000
    gamma: float = 0.99
    gae_lambda: float = 0.95
    advantage: str = "gae"
    normalize_advantages: bool = True
    critic_hidden: tuple[int, ...] = (64, 64)
    critic_lr: float = 2.5e-3
    critic_epochs: int = 5
    critic_minibatches: int = 4
    num_thresholds: int = 8
    search: str = "greedy"
    beam_width: int = 4
    newton_steps: int = 3
    actor_reg: float = 1e-3
    kl_coef: float = 5.0
    entropy_coef: float = 0.0
    replacement: bool = True
    ogb_eps: float = 1e-4
    warm_start_steps: int = 0
    warm_start_lr: float = 7e-4

    @property
    def steps_per_update(self) -> int:
        return self.num_envs * self.rollout_steps

    @property
    def num_updates(self) -> int:
        return max(1, (self.total_steps - self.warm_start_steps) // self.steps_per_update)

    @property
    def warm_start_updates(self) -> int:
        return self.warm_start_steps // self.steps_per_update

    def validate(self, obs_dim: int | None = None) -> NSACConfig:
        """Raise ``ValueError`` naming the first bad field and its allowed range; returns self."""
        for name in ("num_rules", "max_conditions", "num_envs", "rollout_steps", "total_steps",
                     "critic_epochs", "critic_minibatches", "num_thresholds", "beam_width", "newton_steps"):
            _check_int(name, getattr(self, name), 1)
        _check_int("warm_start_steps", self.warm_start_steps, 0)
        if self.num_rules > 256:
            raise ValueError(f"num_rules: expected an integer in [1, 256], got {self.num_rules}")
        if obs_dim is not None and self.max_conditions > max(obs_dim, 1) * 2:
            raise ValueError(
                f"max_conditions: expected an integer in [1, {2 * obs_dim}] for an env with {obs_dim} "
                f"features (two bounds per feature), got {self.max_conditions}"
            )
        for name, low, high in (("gamma", 0.0, 1.0), ("gae_lambda", 0.0, 1.0)):
            _check_float(name, getattr(self, name), low, high)
        for name in ("critic_lr", "warm_start_lr", "ogb_eps"):
            _check_float(name, getattr(self, name), 0.0, math.inf, low_open=True)
        for name in ("actor_reg", "kl_coef", "entropy_coef"):
            _check_float(name, getattr(self, name), 0.0, math.inf)
        if self.advantage not in ADVANTAGES:
            raise ValueError(f"advantage: expected one of {list(ADVANTAGES)}, got {self.advantage!r}")
        if self.search not in SEARCHES:
            raise ValueError(f"search: expected one of {list(SEARCHES)}, got {self.search!r}")
        if not isinstance(self.critic_hidden, tuple) or not self.critic_hidden or not all(
            isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in self.critic_hidden
        ):
            raise ValueError(f"critic_hidden: expected a non-empty tuple of integers >= 1, got {self.critic_hidden!r}")
        for name in ("normalize_advantages", "replacement"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name}: expected true or false, got {getattr(self, name)!r}")
        if not isinstance(self.env, str) or not self.env:
            raise ValueError(f"env: expected an environment id, got {self.env!r}")
        if self.num_envs * self.rollout_steps < self.critic_minibatches:
            raise ValueError(
                f"critic_minibatches: expected at most num_envs * rollout_steps = "
                f"{self.num_envs * self.rollout_steps}, got {self.critic_minibatches}"
            )
        if self.warm_start_steps >= self.total_steps:
            raise ValueError(
                f"warm_start_steps: expected fewer than total_steps = {self.total_steps}, got {self.warm_start_steps}"
            )
        return self

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["critic_hidden"] = list(self.critic_hidden)
        return d

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> NSACConfig:
        """Build from a plain mapping (TOML/JSON); unknown keys and wrong types raise ``ValueError``."""
        fields = {f.name: f for f in dataclasses.fields(cls)}
        kwargs = {}
        for key, value in values.items():
            if key not in fields:
                raise ValueError(f"config: unknown key {key!r}; known keys: {', '.join(fields)}")
            default = fields[key].default
            if key == "critic_hidden":
                if not isinstance(value, (list, tuple)):
                    raise ValueError(f"critic_hidden: expected a list of integers, got {value!r}")
                value = tuple(value)
            elif isinstance(default, bool):
                if not isinstance(value, bool):
                    raise ValueError(f"{key}: expected true or false, got {value!r}")
            elif isinstance(default, int):
                if isinstance(value, bool) or not isinstance(value, int):
                    raise ValueError(f"{key}: expected an integer, got {value!r}")
            elif isinstance(default, float):
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise ValueError(f"{key}: expected a number, got {value!r}")
                value = float(value)
            elif isinstance(default, str) and not isinstance(value, str):
                raise ValueError(f"{key}: expected a string, got {value!r}")
            kwargs[key] = value
        return cls(**kwargs)


def _check_int(name: str, value: Any, low: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ValueError(f"{name}: expected an integer >= {low}, got {value!r}")


def _check_float(name: str, value: Any, low: float, high: float, low_open: bool = False) -> None:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    ok = ok and (value > low if low_open else value >= low) and value <= high
    if not ok:
        bracket = "(" if low_open else "["
        raise ValueError(f"{name}: expected a number in {bracket}{low}, {high}], got {value!r}")
