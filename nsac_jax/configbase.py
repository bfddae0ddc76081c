"""What every learner's config shares: eager field checks with one message style, and
``to_dict``/``from_dict`` for TOML/JSON round trips; and the trainer base every learner builds
from its config (:class:`EnvTrainer`, :func:`build_trainer`).

A config is a frozen dataclass deriving from :class:`ConfigBase`. ``from_dict`` checks each
value against the field's annotation (``bool``, ``int``, ``float``, ``str``, ``tuple[...]``, each
optionally ``| None``) and raises ``ValueError`` naming the key; range checks belong in the
config's own ``validate`` and use the ``check_*`` helpers so messages read the same everywhere.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from typing import Any


def check_int(name: str, value: Any, low: int, high: int | None = None) -> None:
    """``value`` an integer >= ``low`` (and <= ``high`` when given), else ``ValueError``."""
    bad = isinstance(value, bool) or not isinstance(value, int) or value < low
    if high is not None:
        if bad or value > high:
            raise ValueError(f"{name}: expected an integer in [{low}, {high}], got {value!r}")
    elif bad:
        raise ValueError(f"{name}: expected an integer >= {low}, got {value!r}")


def check_float(name: str, value: Any, low: float, high: float, low_open: bool = False) -> None:
    """``value`` a finite number in ``[low, high]`` (``(low, high]`` if ``low_open``)."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    ok = ok and (value > low if low_open else value >= low) and value <= high
    if not ok:
        bracket = "(" if low_open else "["
        raise ValueError(f"{name}: expected a number in {bracket}{low}, {high}], got {value!r}")


def check_bool(name: str, value: Any) -> None:
    if not isinstance(value, bool):
        raise ValueError(f"{name}: expected true or false, got {value!r}")


def check_choice(name: str, value: Any, choices) -> None:
    if value not in choices:
        raise ValueError(f"{name}: expected one of {list(choices)}, got {value!r}")


def check_env(value: Any) -> None:
    if not isinstance(value, str) or not value:
        raise ValueError(f"env: expected an environment id, got {value!r}")


def check_hidden(name: str, value: Any) -> None:
    """A non-empty tuple of layer widths >= 1."""
    if not isinstance(value, tuple) or not value or not all(
        isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in value
    ):
        raise ValueError(f"{name}: expected a non-empty tuple of integers >= 1, got {value!r}")


def _base_type(annotation) -> type | None:
    """``int | None`` -> int, ``tuple[int, ...]`` -> tuple; None for anything else."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        return _base_type(args[0]) if len(args) == 1 else None
    if origin is tuple or annotation is tuple:
        return tuple
    return annotation if annotation in (bool, int, float, str) else None


def coerce_field(key: str, kind: type | None, value: Any) -> Any:
    """Check one mapping value against its field's base type; lists become tuples."""
    if kind is tuple:
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{key}: expected a list, got {value!r}")
        return tuple(value)
    if kind is bool:
        check_bool(key, value)
    elif kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{key}: expected an integer, got {value!r}")
    elif kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{key}: expected a number, got {value!r}")
        return float(value)
    elif kind is str and not isinstance(value, str):
        raise ValueError(f"{key}: expected a string, got {value!r}")
    return value


class ConfigBase:
    """Mixin for frozen config dataclasses: ``to_dict`` and a type-checked ``from_dict``."""

    def to_dict(self) -> dict[str, Any]:
        """Plain values (tuples as lists), loadable by ``from_dict``."""
        d = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_dict(cls, values: dict[str, Any]):
        """Build from a plain mapping (TOML/JSON); unknown keys and wrong types raise ``ValueError``."""
        fields = {f.name: f for f in dataclasses.fields(cls)}
        hints = typing.get_type_hints(cls)
        kwargs = {}
        for key, value in values.items():
            if key not in fields:
                raise ValueError(f"config: unknown key {key!r}; known keys: {', '.join(fields)}")
            kwargs[key] = coerce_field(key, _base_type(hints[key]), value)
        return cls(**kwargs)


@dataclasses.dataclass(frozen=True)
class EnvTrainer:
    """What every learner's trainer holds (built by :func:`build_trainer`): its validated config,
    the env and env params it trains on, and that env's ``envs.EnvSpec``."""

    config: Any
    env: Any
    env_params: Any
    spec: Any

    @property
    def obs_dim(self) -> int:
        return self.spec.obs_dim

    @property
    def num_actions(self) -> int:
        return self.spec.num_actions


def build_trainer(trainer_cls, config_cls, config):
    """Type-check ``config``, make its env, validate the config against the env (``ValueError``
    naming the bad field) and build ``trainer_cls(config, env, env_params, spec)``."""
    import envs

    if not isinstance(config, config_cls):
        raise TypeError(f"config: expected a {config_cls.__name__}, got {type(config).__name__}")
    env, env_params = envs.make(config.env)
    spec = envs.spec(config.env)
    config.validate(spec)
    return trainer_cls(config, env, env_params, spec)
