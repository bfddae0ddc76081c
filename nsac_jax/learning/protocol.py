"""The learner protocol every learner (NSAC and each baseline) implements, and its one result type.

A learner is a frozen :class:`Learner` built from its config by :func:`build_learner`; all its
methods are pure and jittable, so seeds are one ``jax.vmap`` away:

- ``init(key) -> state``: a ``flax.struct`` dataclass holding everything an update carries;
- ``update(state, setting) -> (state, metrics)``: one update; ``metrics`` holds at least
  ``env_steps`` and ``return_mean`` (scalars), and ``finite`` where the learner can check its
  numbers; ``setting`` is the static setting of the current :class:`Phase` (None for learners
  with one phase);
- ``phases() -> tuple[Phase, ...]``: the run as phases of updates of one static shape each (one
  phase of ``config.num_updates`` updates unless the learner's update shape changes during the
  run, as SYMPOL's growing rollout buffer does);
- ``run(state, num_updates, setting=None, first_update=None) -> (state, metrics [num_updates])``:
  updates of one phase in one ``lax.scan``; ``first_update``, where the caller gives it, is the
  run's index of the first of them (counted over all phases), an int or an int32 scalar that is
  not batched under the vmap over seeds (every seed is at the same update), so a learner may
  branch on its schedule with ``lax.cond`` and run only one branch (NSAC's ``search_every``);
- ``result(state, metrics) -> TrainResult``;
- ``greedy(state, obs [M, d], mask [M, A] | None) -> actions [M]`` (the arg-max over legal actions);
- ``sample(state, key, obs [M, d], mask [M, A] | None) -> actions [M]``: the stochastic policy the
  learner ends training with (its softmax, or epsilon-greedy at the final epsilon for the
  value-based learners), which the run driver evaluates beside the greedy one;
- ``policy_json(state) -> dict | None``: one seed's policy file (None where there is no format).

``make_train(config) -> train(key) -> TrainResult`` (purejaxrl's shape) is :func:`train_function`
of the learner. The learners ``nsac train --algo`` offers are registered in
:mod:`nsac_jax.running.learners`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
from flax import struct


class Phase(NamedTuple):
    """``updates`` updates of ``steps_per_update`` env steps each (per seed), all with the static
    ``setting`` passed to ``update``."""

    updates: int
    steps_per_update: int
    setting: Any = None


@struct.dataclass
class TrainResult:
    """Outcome of ``train(key)`` for every learner: the final state and the per-update metrics
    (``[U]`` arrays; under ``vmap`` every leaf gains a leading seed axis). NSAC's state holds the
    rule ``ensemble`` and the ``critic_params``, which are offered here directly."""

    state: Any
    metrics: dict[str, jax.Array]

    @property
    def ensemble(self):
        """The rule actor (``RuleEnsemble``) of an NSAC state."""
        return self.state.ensemble

    @property
    def critic_params(self):
        """The critic's parameters, for learners that have one."""
        return self.state.critic_params


@dataclasses.dataclass(frozen=True)
class Learner:
    """What every learner holds: its validated config, the env and env params it trains on, and
    that env's ``envs.EnvSpec``; plus the protocol methods written once for all learners."""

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

    @property
    def masked(self) -> bool:
        """Whether the learner honours the env's action masks (``config.action_mask``)."""
        return self.config.action_mask

    def legal(self, mask: jax.Array) -> jax.Array | None:
        """The rollout's legal actions ``mask`` [..., A] where the learner honours masks, else None
        (every action legal: the unmasked computation, op for op)."""
        return mask if self.masked else None

    def phases(self) -> tuple[Phase, ...]:
        """One phase of ``config.num_updates`` updates of ``config.steps_per_update`` env steps."""
        return (Phase(self.config.num_updates, self.config.steps_per_update),)

    def run(self, state, num_updates: int, setting=None, first_update=None):
        """``num_updates`` updates of one phase's ``setting`` in one scan (``first_update``: see the
        module docstring; unused here). -> (state, metrics with [num_updates] leaves)."""
        return jax.lax.scan(lambda s, _: self.update(s, setting), state, None, length=num_updates)

    def result(self, state, metrics) -> TrainResult:
        return TrainResult(state, metrics)

    def policy_json(self, state) -> dict | None:
        """One seed's policy file; learners without a file format return None."""
        return None


def build_learner(learner_cls, config_cls, config):
    """Type-check ``config``, make its env, validate the config against the env (``ValueError``
    naming the bad field) and build ``learner_cls(config, env, env_params, spec)``."""
    import envs

    if not isinstance(config, config_cls):
        raise TypeError(f"config: expected a {config_cls.__name__}, got {type(config).__name__}")
    env, env_params = envs.make(config.env)
    spec = envs.spec(config.env)
    config.validate(spec)
    return learner_cls(config, env, env_params, spec)


def train_function(learner: Learner):
    """``train(key) -> TrainResult``: the learner's whole run as one pure function, to ``jit``
    and ``vmap`` over seeds."""

    def train(key: jax.Array) -> TrainResult:
        state, pieces, first = learner.init(key), [], 0
        for phase in learner.phases():
            state, metrics = learner.run(state, phase.updates, phase.setting, first)
            pieces.append(metrics)
            first += phase.updates
        metrics = jax.tree.map(lambda *parts: jax.numpy.concatenate(parts), *pieces)
        return learner.result(state, metrics)

    return train
