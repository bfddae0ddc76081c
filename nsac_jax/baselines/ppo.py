"""PPO with MLP actor and critic (SB3's PPO / purejaxrl, in the JAX style of NSAC).

One update: roll out ``num_envs`` (E) envs for ``rollout_steps`` (S) steps with the softmax
policy (the same :func:`nsac_jax.learning.rollout.collect` as NSAC), GAE(``gae_lambda``) advantages
(:mod:`nsac_jax.learning.advantages`), then ``num_epochs`` shuffled passes of minibatches of
``minibatch_size`` samples (:func:`nsac_jax.learning.networks.fit_minibatches`) of Adam on the clipped
surrogate ``-min(r A, clip(r, 1 +- eps) A) + vf_coef (V - R)^2 - ent_coef H`` with advantages
normalised per minibatch. E and S are the same fields as ``NSACConfig``'s, so the throughput
benchmark can run both learners with the same rollout shape.

Defaults per env (``PPOConfig.ZOO``, from rl-baselines3-zoo ``hyperparams/ppo.yml``; unlisted
fields are SB3's PPO defaults: clip 0.2, vf_coef 0.5, max_grad_norm 0.5, Adam eps 1e-5, ent_coef 0,
pi/vf nets 64x64 tanh):

| env | E | S | minibatch | epochs | gamma | lambda | lr | clip | total_steps |
| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |
| CartPole-v1 | 8 | 32 | 256 | 20 | 0.98 | 0.8 | 1e-3 linear | 0.2 linear | 100k |
| Acrobot-v1 (+ normalize_obs) | 16 | 256 | 64 | 4 | 0.99 | 0.94 | 3e-4 | 0.2 | 1M |
| MountainCar-v0 (+ normalize_obs) | 16 | 16 | 64 | 4 | 0.99 | 0.98 | 3e-4 | 0.2 | 1M |
| HVAC surrogates (no zoo entry: SB3 defaults + normalize_obs) | 8 | 256 | 64 | 10 | 0.99 | 0.95 | 3e-4 | 0.2 | 1M |
| others (no zoo entry: SB3 defaults, vectorised) | 8 | 256 | 64 | 10 | 0.99 | 0.95 | 3e-4 | 0.2 | 1M |

``normalize_obs`` (:class:`~nsac_jax.baselines.common.NeuralConfig`): the networks see
observations normalised by running statistics, which are updated after each rollout (the whole
update, acting included, uses the statistics it started with, so the first PPO epoch starts at
ratio 1). Deviations from SB3: VecNormalize's reward normalisation is not done; the linear
schedules decay per optimizer step rather than per env step (the same line, sampled differently).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from nsac_jax.baselines.common import BaselineTrainer, NeuralConfig, all_finite, linear_schedule, obs_input
from nsac_jax.core.rules import entropy as policy_entropy
from nsac_jax.core.rules import masked_logits
from nsac_jax.learning import advantages as adv_lib
from nsac_jax.learning.networks import fit_minibatches, mlp_policy, normalize_advantages
from nsac_jax.learning.normalize import RunningStats, init_stats, update_stats
from nsac_jax.learning.protocol import Phase, build_learner, train_function
from nsac_jax.learning.rollout import EnvRunner, collect, recent_return, reset_runner
from nsac_jax.util.configfields import check_bool, check_choice, check_float, check_hidden, check_int, omit_at_default

SCHEDULES = ("constant", "linear")


@dataclasses.dataclass(frozen=True)
class PPOConfig(NeuralConfig):
    """PPO settings; ``None`` fields take the env's zoo/default value (module docstring).

    ``num_envs`` x ``rollout_steps`` env steps per update, ``total_steps`` per seed;
    ``num_epochs`` passes of minibatches of ``minibatch_size`` (SB3's batch_size); Adam at ``lr``
    (``lr_schedule`` "constant" or "linear" to 0), clip range ``clip_range`` (``clip_schedule``),
    ``ent_coef``, ``vf_coef``, ``max_grad_norm``, ``normalize_advantages``; ``hidden`` widths.
    ``init_seed`` -1: every seed draws its own actor and critic initialisation; ``>= 0``: every
    seed starts from one fixed initialisation drawn from ``init_seed`` (keys ``INIT_FOLD`` apart
    from every run key), and only its rollouts, minibatches and evaluation differ (the SYMPOL
    authors' trainings share one initialisation; README, 'Tree policies').
    ``truncation_terminal``: a step truncated by the time limit is not bootstrapped either, as if
    the episode had ended there (the GAE of purejaxrl and of the SYMPOL authors' code, which see
    gymnax's one ``done``); the default bootstraps it from the critic's value of the next state."""

    ZOO: ClassVar[dict[str, dict[str, Any]]] = {
        "CartPole-v1": dict(num_envs=8, rollout_steps=32, minibatch_size=256, num_epochs=20, gamma=0.98,
                            gae_lambda=0.8, lr=1e-3, lr_schedule="linear", clip_range=0.2,
                            clip_schedule="linear", total_steps=100_000),
        "Acrobot-v1": dict(num_envs=16, rollout_steps=256, gae_lambda=0.94, num_epochs=4, total_steps=1_000_000,
                           normalize_obs=True),
        "MountainCar-v0": dict(num_envs=16, rollout_steps=16, gae_lambda=0.98, num_epochs=4, total_steps=1_000_000,
                               normalize_obs=True),
    }
    DEFAULTS: ClassVar[dict[str, Any]] = dict(
        num_envs=8, rollout_steps=256, minibatch_size=64, num_epochs=10, gamma=0.99, gae_lambda=0.95, lr=3e-4,
        lr_schedule="constant", clip_range=0.2, clip_schedule="constant", total_steps=1_000_000, normalize_obs=False,
    )

    env: str = "CartPole-v1"
    num_envs: int | None = None
    rollout_steps: int | None = None
    total_steps: int | None = None
    minibatch_size: int | None = None
    num_epochs: int | None = None
    gamma: float | None = None
    gae_lambda: float | None = None
    lr: float | None = None
    lr_schedule: str | None = None
    clip_range: float | None = None
    clip_schedule: str | None = None
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    adam_eps: float = 1e-5
    normalize_advantages: bool = True
    hidden: tuple[int, ...] = (64, 64)
    init_seed: int = omit_at_default(-1)
    truncation_terminal: bool = omit_at_default(False)

    @property
    def num_minibatches(self) -> int:
        return max(1, self.steps_per_update // self.minibatch_size)

    def validate(self, spec=None) -> PPOConfig:
        super().validate(spec)
        check_int("minibatch_size", self.minibatch_size, 1, self.num_envs * self.rollout_steps)
        check_int("num_epochs", self.num_epochs, 1)
        for name in ("gamma", "gae_lambda"):
            check_float(name, getattr(self, name), 0.0, 1.0)
        for name in ("lr", "clip_range", "max_grad_norm", "adam_eps"):
            check_float(name, getattr(self, name), 0.0, math.inf, low_open=True)
        for name in ("ent_coef", "vf_coef"):
            check_float(name, getattr(self, name), 0.0, math.inf)
        check_choice("lr_schedule", self.lr_schedule, SCHEDULES)
        check_choice("clip_schedule", self.clip_schedule, SCHEDULES)
        check_bool("normalize_advantages", self.normalize_advantages)
        check_bool("truncation_terminal", self.truncation_terminal)
        check_hidden("hidden", self.hidden)
        check_int("init_seed", self.init_seed, -1, 2**31 - 1)
        return self


INIT_FOLD = 2**20  # shared initialisation keys: split(fold_in(key(init_seed), INIT_FOLD))


def shared_init_keys(init_seed: int) -> tuple[jax.Array, jax.Array]:
    """(actor key, critic key) of ``init_seed``'s shared initialisation: folded away from
    ``key(init_seed)``, whose ``fold_in``/``split`` children are the run keys of ``nsac train --seed
    init_seed``'s seeds."""
    return tuple(jax.random.split(jax.random.fold_in(jax.random.key(init_seed), INIT_FOLD)))


@struct.dataclass
class PPOState:
    runner: EnvRunner
    params: Any  # (actor params, critic params)
    opt_state: Any
    obs_stats: RunningStats
    key: jax.Array
    update: jax.Array


class RolloutShape(NamedTuple):
    """The static shape of a PPO update: ``rollout_steps`` per env, ``minibatches`` per epoch, and
    where the phase starts (``first_update``, ``first_env_steps``) for the ``env_steps`` metric."""

    rollout_steps: int
    minibatches: int
    first_update: int = 0
    first_env_steps: int = 0


def clipped_surrogate(logp_all, action, old_logp, adv, clip, normalize: bool, mask=None):
    """PPO's policy terms over a minibatch: log-probabilities [n, A] of the current policy,
    actions [n], the acting policy's log-probabilities of them [n], advantages [n] (normalised
    per minibatch when ``normalize``), the legal actions ``mask`` [n, A] (None: all). ->
    (``-mean(min(r A, clip(r, 1 +- clip) A))``, mean entropy over the legal actions)."""
    logp = jnp.take_along_axis(logp_all, action[:, None], axis=-1)[:, 0]
    if normalize:
        adv = normalize_advantages(adv)
    ratio = jnp.exp(logp - old_logp)
    surrogate = jnp.minimum(ratio * adv, jnp.clip(ratio, 1.0 - clip, 1.0 + clip) * adv)
    return -jnp.mean(surrogate), jnp.mean(policy_entropy(logp_all, mask))


@dataclasses.dataclass(frozen=True)
class PPOTrainer(BaselineTrainer):
    """PPO on the learner protocol. The actor is reached only through ``actor_init``,
    ``log_probs``, ``acting`` and ``greedy``, the optimisation through ``optimizer(shape)`` and
    the update's :class:`RolloutShape`, so a learner with another actor (the tree actors of
    :mod:`nsac_jax.baselines.trees`) reuses the rest."""

    @property
    def shape(self) -> RolloutShape:
        return RolloutShape(self.config.rollout_steps, self.config.num_minibatches)

    def phases(self) -> tuple[Phase, ...]:
        return (Phase(self.config.num_updates, self.config.steps_per_update, self.shape),)

    def steps_before(self, state: PPOState, shape: RolloutShape) -> jax.Array:
        """Env steps per seed done before the update ``state`` is at, within a phase of ``shape``."""
        return shape.first_env_steps + (state.update - shape.first_update) * self.config.num_envs * shape.rollout_steps

    def optimizer(self, shape: RolloutShape | None = None, state=None) -> optax.GradientTransformation:
        """One optimizer over (actor, critic) params: Adam on the summed loss, clipped. ``state``
        (None at init) is the state it will update from, for learners whose steps depend on it."""
        c = self.config
        lr = c.lr
        if c.lr_schedule == "linear":
            lr = optax.linear_schedule(c.lr, 0.0, c.num_updates * c.num_epochs * c.num_minibatches)
        return optax.chain(optax.clip_by_global_norm(c.max_grad_norm), optax.adam(lr, eps=c.adam_eps))

    def actor_init(self, key: jax.Array, obs: jax.Array):
        return self.actor.init(key, obs)

    def log_probs(self, actor_params, obs: jax.Array, mask: jax.Array | None = None) -> jax.Array:
        """Log-probabilities of the training policy: obs [N, d] (network inputs), legal actions
        mask [N, A] (None: all) -> [N, A], illegal actions at -inf."""
        return jax.nn.log_softmax(masked_logits(self.actor.apply(actor_params, obs), mask))

    def acting(self, actor_params, inputs):
        """The rollout policy ``act(key, obs, mask) -> (actions, log_probs)`` (``inputs``: obs ->
        network input)."""
        return mlp_policy(self.actor, actor_params, inputs)

    def init(self, key: jax.Array) -> PPOState:
        env_key, actor_key, critic_key, key = jax.random.split(key, 4)
        if self.config.init_seed >= 0:
            actor_key, critic_key = shared_init_keys(self.config.init_seed)
        runner = reset_runner(env_key, self.env, self.env_params, self.config.num_envs, self.masked)
        params = (self.actor_init(actor_key, runner.obs), self.critic.init(critic_key, runner.obs))
        return PPOState(runner, params, self.optimizer(self.phases()[0].setting).init(params),
                        update_stats(init_stats(self.obs_dim), runner.obs), key, jnp.zeros((), jnp.int32))

    def loss(self, clip):
        c, critic = self.config, self.critic

        def loss_fn(params, batch):
            obs, action, old_logp, adv, target, mask = batch
            policy_loss, entropy = clipped_surrogate(self.log_probs(params[0], obs, mask), action, old_logp, adv, clip,
                                                     c.normalize_advantages, mask)
            value_loss = jnp.mean((critic.apply(params[1], obs) - target) ** 2)
            return policy_loss + c.vf_coef * value_loss - c.ent_coef * entropy

        return loss_fn

    def advantages(self, traj, values: jax.Array, next_values: jax.Array) -> tuple[jax.Array, jax.Array]:
        """GAE(``gae_lambda``) advantages and critic targets [S, E] of a rollout ``traj`` [S, E]
        with the critic's ``values`` and ``next_values`` [S, E]; a truncated step bootstraps
        unless ``truncation_terminal``."""
        c = self.config
        terminal = traj.done if c.truncation_terminal else traj.terminated
        return adv_lib.advantages("gae", values, next_values, traj.reward, terminal, traj.done, c.gamma, c.gae_lambda)

    def update(self, state: PPOState, shape: RolloutShape | None = None):
        c = self.config
        shape = shape or self.shape
        key, rollout_key, fit_key = jax.random.split(state.key, 3)
        actor_params, critic_params = state.params
        inputs = obs_input(c, state.obs_stats)
        runner, traj = collect(rollout_key, self.env, self.env_params, state.runner,
                               self.acting(actor_params, inputs), shape.rollout_steps)
        obs = inputs(traj.obs)
        values = self.critic.apply(critic_params, obs)
        next_values = self.critic.apply(critic_params, inputs(traj.next_obs))
        adv, targets = self.advantages(traj, values, next_values)
        n = c.num_envs * shape.rollout_steps
        old_logp = jnp.take_along_axis(traj.log_probs, traj.action[..., None], axis=-1)[..., 0]
        data = (obs.reshape(n, self.obs_dim), traj.action.reshape(n), old_logp.reshape(n),
                adv.reshape(n), targets.reshape(n), traj.mask.reshape(n, self.num_actions))
        clip = c.clip_range
        if c.clip_schedule == "linear":
            clip = linear_schedule(c.clip_range, state.update / c.num_updates)
        optimizer = self.optimizer(shape, state)
        params, opt_state, loss = fit_minibatches(fit_key, state.params, state.opt_state, optimizer, self.loss(clip),
                                                  data, c.num_epochs, shape.minibatches)
        metrics = {
            "env_steps": self.steps_before(state, shape) + n,
            "return_mean": recent_return(runner),
            "loss": loss,
            "entropy": jnp.mean(policy_entropy(traj.log_probs, traj.mask)),
            "finite": all_finite(params),
        }
        state = state.replace(runner=runner, params=params, opt_state=opt_state,
                              obs_stats=update_stats(state.obs_stats, traj.obs), key=key, update=state.update + 1)
        return state, metrics

    def greedy(self, state: PPOState, obs: jax.Array, mask: jax.Array | None = None) -> jax.Array:
        logits = masked_logits(self.actor.apply(state.params[0], obs_input(self.config, state.obs_stats)(obs)), mask)
        return jnp.argmax(logits, axis=-1).astype(jnp.int32)

    def sample(self, state: PPOState, key: jax.Array, obs: jax.Array, mask: jax.Array | None = None) -> jax.Array:
        """Actions drawn from the rollout policy (``acting``): obs [M, d], mask [M, A] -> [M]."""
        return self.acting(state.params[0], obs_input(self.config, state.obs_stats))(key, obs, mask)[0]


def make_trainer(config: PPOConfig) -> PPOTrainer:
    return build_learner(PPOTrainer, PPOConfig, config)


def make_train(config: PPOConfig):
    """``train(key) -> TrainResult``, to ``jit``/``vmap`` over seeds."""
    return train_function(make_trainer(config))
