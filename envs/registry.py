"""Environment registry: ``make``, ``spec`` and ``list_envs`` over built-in, gymnax and prefixed ids.

Every environment follows gymnax 1.x's functional API:
``obs, state = env.reset(key, params)`` and
``obs, state, reward, terminated, truncated, info = env.step(key, state, action, params)``.

Three kinds of id resolve here: ids registered with :func:`register` (each env module registers
its own, with its feature and action names), gymnax's ids with a discrete action space (passed
through, names ``x0..``/``a0..``), and ids under a prefix registered with :func:`register_prefix`
(``sinergym:<id>``: real EnergyPlus behind a host callback). The registry imports no env module,
so nothing imports it back in a cycle.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Any

import gymnax

# gymnax ids that need network access or have no discrete action space.
_GYMNAX_UNAVAILABLE = {"MNISTBandit-bsuite"}


@dataclasses.dataclass(frozen=True)
class EnvSpec:
    """Static description of an environment: names and sizes of its features and actions, and
    ``host_bound`` (stepped through a host callback, so its envs batch within one seed but its
    seeds run one after another), and whether it has action masks (an ``env.action_mask(state,
    params) -> [A] bool`` method, and ``info["action_mask"]`` from ``step``, as gymnasium's Taxi-v3),
    and whether it has an exact return (an ``env.exact_return(params, act) -> float`` method, the
    expected return of the deterministic policy ``act(obs [M, d]) -> [M]``, as Blackjack's DP)."""

    id: str
    feature_names: tuple[str, ...]
    action_names: tuple[str, ...]
    host_bound: bool = False
    has_action_mask: bool = False
    has_exact_return: bool = False

    @property
    def obs_dim(self) -> int:
        return len(self.feature_names)

    @property
    def num_actions(self) -> int:
        return len(self.action_names)


@dataclasses.dataclass(frozen=True, eq=False)  # compared and hashed by identity: a registration is its token
class _Entry:
    factory: Callable[[], tuple[Any, Any]]
    feature_names: tuple[str, ...] | None  # None: derived from the observation space
    action_names: tuple[str, ...] | None
    family: str | None  # the env whose per-env defaults apply, a variant's base env (its own rows win); None: itself
    host_bound: bool


@dataclasses.dataclass(frozen=True)
class _Prefix:
    """``resolve(rest) -> (env, env_params, feature_names, action_names)`` for ids ``prefix + rest``."""

    resolve: Callable[[str], tuple[Any, Any, tuple[str, ...], tuple[str, ...]]]
    host_bound: bool
    help: str


_REGISTRY: dict[str, _Entry] = {}
_PREFIXES: dict[str, _Prefix] = {}


def register(
    env_id: str,
    factory: Callable[[], tuple[Any, Any]],
    feature_names: tuple[str, ...] | None = None,
    action_names: tuple[str, ...] | None = None,
    family: str | None = None,
    host_bound: bool | None = None,
) -> None:
    """Register ``factory() -> (env, env_params)`` under ``env_id``; ``family`` names the env
    whose per-env learner defaults this one shares (e.g. a short-episode variant's base env; a
    learner's row for ``env_id`` itself, where there is one, updates them);
    ``host_bound`` defaults to that of the id's prefix (``sinergym:``), else False."""
    if host_bound is None:
        prefix = _prefix_of(env_id)
        host_bound = prefix is not None and _PREFIXES[prefix].host_bound
    _REGISTRY[env_id] = _Entry(factory, feature_names, action_names, family, host_bound)
    _gymnax_discrete_ids.cache_clear()


def registration(env_id: str) -> Any:
    """A hashable token of ``env_id``'s registration that changes when the id is registered again
    (None for gymnax's own ids, whose definition is fixed): a cache of compiled functions of an env
    keys on it, so a re-registered id is compiled afresh."""
    return _REGISTRY.get(env_id)


def register_prefix(prefix: str, resolve, host_bound: bool, help: str) -> None:
    """Resolve every id ``prefix + rest`` by ``resolve(rest) -> (env, env_params, feature_names,
    action_names)``, called once per id (the result is registered under the full id)."""
    _PREFIXES[prefix] = _Prefix(resolve, host_bound, help)


def family(env_id: str) -> str:
    """The id whose per-env defaults ``env_id`` takes: its registered ``family``, else itself."""
    entry = _REGISTRY.get(env_id)
    return entry.family if entry is not None and entry.family else env_id


@functools.cache
def _gymnax_discrete_ids() -> tuple[str, ...]:
    ids = []
    for env_id in gymnax.registered_envs:
        if env_id in _GYMNAX_UNAVAILABLE or env_id in _REGISTRY:
            continue
        env, params = gymnax.make(env_id)
        if hasattr(env.action_space(params), "n"):
            ids.append(env_id)
    return tuple(ids)


def list_envs() -> list[str]:
    """Every id that ``make`` accepts (besides the prefixed ids), built-ins first."""
    return [i for i in _REGISTRY if not _prefix_of(i)] + list(_gymnax_discrete_ids())


def _prefix_of(env_id: str) -> str | None:
    return next((p for p in _PREFIXES if env_id.startswith(p)), None)


def is_known(env_id: str) -> bool:
    """Whether ``make`` accepts ``env_id`` by its form (a prefixed id may still fail to start)."""
    return isinstance(env_id, str) and (
        env_id in _REGISTRY or _prefix_of(env_id) is not None
        or (env_id in gymnax.registered_envs and env_id in _gymnax_discrete_ids()))


def unknown_message(env_id: str) -> str:
    """One line naming ``env_id`` and the ids (and prefixes) that are valid."""
    prefixes = "".join(f" (or {p.help})" for p in _PREFIXES.values())
    return f"unknown environment {env_id!r}; valid ids: {', '.join(list_envs())}{prefixes}"


def make(env_id: str) -> tuple[Any, Any]:
    """Return ``(env, env_params)`` for ``env_id``; raises ``ValueError`` for unknown ids."""
    if not isinstance(env_id, str):
        raise TypeError(f"env: expected a string id, got {type(env_id).__name__}")
    if env_id in _REGISTRY:
        return _REGISTRY[env_id].factory()
    prefix = _prefix_of(env_id)
    if prefix is not None:
        resolver = _PREFIXES[prefix]
        env, params, features, actions = resolver.resolve(env_id.removeprefix(prefix))
        register(env_id, lambda: (env, params), tuple(features), tuple(actions))
        return env, params
    if env_id in gymnax.registered_envs and env_id not in _GYMNAX_UNAVAILABLE:
        env, params = gymnax.make(env_id)
        if not hasattr(env.action_space(params), "n"):
            raise ValueError(
                f"env: {env_id!r} has a continuous action space; NSAC needs discrete actions"
            )
        return env, params
    raise ValueError(f"env: {unknown_message(env_id)}")


def spec(env_id: str) -> EnvSpec:
    """Feature and action names of ``env_id`` (``x0..x{d-1}`` / ``a0..a{m-1}`` by default)."""
    env, params = make(env_id)
    entry = _REGISTRY.get(env_id)
    features = entry.feature_names if entry else None
    actions = entry.action_names if entry else None
    if features is None:
        shape = env.observation_space(params).shape
        features = tuple(f"x{i}" for i in range(math.prod(shape)))
    if actions is None:
        actions = tuple(f"a{i}" for i in range(int(env.action_space(params).n)))
    return EnvSpec(env_id, tuple(features), tuple(actions), entry.host_bound if entry else False,
                   callable(getattr(env, "action_mask", None)), callable(getattr(env, "exact_return", None)))
