"""The paper's interpretable competitors: PPO with a decision-tree actor and an MLP critic.

Both reuse :class:`~nsac_jax.baselines.ppo.PPOTrainer` whole (rollout, GAE, clipped surrogate,
minibatch epochs); only the actor, the optimizer and the rollout shapes differ. The critic sees
the raw observations, as the tree does (``normalize_obs`` is refused).

**SYMPOL** (Marton et al., ICLR 2025): the actor is a GradTree (:mod:`nsac_jax.core.trees`), a
hard axis-aligned tree of depth ``depth`` (7) learned through straight-through gradients; what
acts, what is evaluated and what is saved is that same hard tree. Its stabilising details, as
the authors' code (``ppo_gymnax.py``) runs them, shared by both learners where their runs use them:

- *dynamic rollout buffer* (``dynamic_buffer``; SYMPOL only, as their runs pass
  ``--dynamic_buffer`` for SYMPOL alone): the run is split into ``buffer_stages`` (8) equal
  shares of ``total_steps``; in stage k = 0..7 each update collects ``rollout_steps * 2^k``
  steps per env (``rollout_steps`` is the initial length: the paper's ``n_steps // 8``, at
  least 16). The stage of an update is ``ceil((g + 1) K / (T + 1)) - 1`` for ``g`` env steps
  done, as in their loop;
- *dynamic batch size* (``dynamic_batch``; both, their default): minibatches stay
  ``minibatch_size`` samples, but in stage k the actor's gradients are averaged over ``2^k``
  minibatches per optimizer step (gradient accumulation, ``optax.MultiSteps``), so its batch
  grows through the run; the critic steps every minibatch;
- *separate optimizers*: the critic has its own AdamW (``lr``; D-SDT's Adam, as their D-SDT
  configs set ``adamW`` false), each clipped to global norm ``max_grad_norm``; SYMPOL's actor has Adam on the split values (``lr_split_values``) and
  AdamW (``weight_decay``) on the split logits (``lr_split_logits``) and the leaves
  (``lr_leaves``);
- *plateau schedule* (``reduce_lr``; SYMPOL only, as their tuned configs set it): the actor's
  learning rates follow :class:`TreeTrainer`'s reduce-on-plateau of 5 greedy episodes every
  50k env steps.

Per-env hyperparameters are the authors' tuned ones (``configs.py`` of their repository):

| env | E | initial S | epochs | gamma | lambda | ent | vf | lr split values / logits / leaves | critic lr |
| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |
| CartPole-v1 | 7 | 64 | 7 | 0.99 | 0.95 | 0.2 | 0.5 | 2.22e-4 / 2.55e-2 / 1.95e-2 | 1.33e-3 |
| Acrobot-v1 | 8 | 16 | 7 | 0.99 | 0.95 | 0.0 | 0.25 | 2.01e-4 / 5.20e-2 / 5.37e-3 | 3.55e-4 |
| MountainCar-v0 | 9 | 16 | 6 | 0.95 | 0.8 | 0.2 | 0.75 | 3.48e-4 / 1.39e-4 / 2.02e-3 | 7.58e-4 |
| others (their argument defaults) | 8 | 32 | 5 | 0.99 | 0.95 | 0.01 | 0.5 | 1e-3 / 1e-3 / 1e-3 | 1e-3 |

Everywhere: clip range 0.1, minibatch 64, no advantage normalisation on the three tuned envs
(on elsewhere), gradient clipping at 1000 (i.e. none), critic MLP 256x256 with ReLU (our
orthogonal initialisation; theirs, flax's default, with ``critic_init = "lecun_normal"``), 1M steps. Their
tuned configs also switch on stochastic weight averaging (``optax_swag``); that transformation
only gathers iterate statistics in the optimizer state and passes the updates through, and
their evaluation reads the parameters, so it does not change the tree and is not run here.

**D-SDT** (Silva et al., AISTATS 2020): the actor is a soft decision tree trained with PPO (one
Adam, static rollouts, the growing actor batch; their D-SDT runs pass no ``--dynamic_buffer``,
and their ``static_batch`` default leaves the batch growing, their comment "do not accumulate
gradients for SDT's" notwithstanding), with the plateau schedule off on the three tuned envs
(the configs they run D-SDT with set ``reduce_lr`` false) and on elsewhere (their argument default),
in the form the SYMPOL authors run as their D-SDT baseline:
entmax feature weights per node and entmax splits at ``temperature``, leaves mixing logits
(:mod:`nsac_jax.core.trees`); the policy that is evaluated and saved is its discretisation
:func:`~nsac_jax.core.trees.crisp_soft_tree` (each split's heaviest feature, arg-max leaves).
Per-env values are those the SYMPOL authors run their D-SDT baseline with: their soft-SDT configs
(``s-marton/SYMPOL``'s ``args.py`` maps ``d-sdt`` to ``value['sdt']``), which by our reading of
their search were tuned on the soft tree's return, not on the discretised tree's:

| env | depth | E | S | minibatch | epochs | ent | lr actor / critic | max grad norm | temperature | norm. adv. | plateau |
| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |
| CartPole-v1 | 7 | 15 | 512 | 128 | 4 | 0.0 | 9.26e-4 / 1.24e-4 | 0.1 | 1.0 | yes | off |
| Acrobot-v1 | 6 | 6 | 128 | 128 | 10 | 0.1 | 1.68e-3 / 3.20e-4 | 0.1 | 0.5 | no | off |
| MountainCar-v0 | 8 | 4 | 128 | 64 | 3 | 0.0 | 3.94e-3 / 2.47e-3 | 0.5 | 1.0 | yes | off |
| others | 7 | 8 | 256 | 128 | 5 | 0.01 | 1e-3 / 1e-3 | 0.5 | 1.0 | yes | on |
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import optax
from flax import struct
from optax.contrib import ReduceLROnPlateauState, reduce_on_plateau

from nsac_jax.baselines.ppo import PPOConfig, PPOState, PPOTrainer, RolloutShape
from nsac_jax.core import trees
from nsac_jax.core.rules import masked_logits
from nsac_jax.learning.evaluate import episode_limit, evaluate
from nsac_jax.learning.networks import INITS, MLP
from nsac_jax.learning.protocol import Phase, build_learner, train_function
from nsac_jax.util.configfields import check_bool, check_choice, check_float, check_int, omit_at_default

COMMON_DEFAULTS: dict[str, Any] = dict(
    lr_schedule="constant", clip_range=0.1, clip_schedule="constant", total_steps=1_000_000, normalize_obs=False,
    gamma=0.99, gae_lambda=0.95, hidden=(256, 256), adam_eps=1e-8,
)


@dataclasses.dataclass(frozen=True)
class TreeConfig(PPOConfig):
    """PPO settings of a tree actor (``lr``: the critic's learning rate, ``hidden``: its layers),
    plus the tree ``depth``; ``None`` fields take the env's value (module docstring)."""

    LOCAL: ClassVar[dict[str, dict[str, Any]]] = {}  # no observation normalisation anywhere

    ent_coef: float | None = None
    vf_coef: float | None = None
    max_grad_norm: float | None = None
    normalize_advantages: bool | None = None
    hidden: tuple[int, ...] | None = None
    adam_eps: float | None = None
    depth: int | None = None
    dynamic_buffer: bool | None = None
    dynamic_batch: bool = True
    buffer_stages: int = 8
    reduce_lr: bool | None = None
    eval_every: int = 50_000
    plateau_episodes: int = 5
    plateau_patience: int = 3
    plateau_factor: float = 0.5
    critic_init: str = omit_at_default("orthogonal")

    def validate(self, spec=None):
        super().validate(spec)
        check_int("depth", self.depth, 1, 12)
        check_choice("critic_init", self.critic_init, INITS)
        if self.normalize_obs:
            raise ValueError("normalize_obs: expected false (the tree's thresholds are read on raw observations)")
        check_bool("dynamic_buffer", self.dynamic_buffer)
        check_bool("dynamic_batch", self.dynamic_batch)
        check_int("buffer_stages", self.buffer_stages, 1, 16)
        check_bool("reduce_lr", self.reduce_lr)
        check_int("eval_every", self.eval_every, 1)
        check_int("plateau_episodes", self.plateau_episodes, 1, 10_000)
        check_int("plateau_patience", self.plateau_patience, 1, 10_000)
        check_float("plateau_factor", self.plateau_factor, 0.0, 1.0, low_open=True)
        if self.plateau_factor == 1.0:
            raise ValueError("plateau_factor: expected a number in (0, 1), got 1.0")
        return self

    def stage_rollout_steps(self, stage: int) -> int:
        """Steps per env of an update in buffer stage ``stage``: ``rollout_steps * 2^stage`` with
        ``dynamic_buffer``, else ``rollout_steps``."""
        return self.rollout_steps * (2**stage if self.dynamic_buffer else 1)

    def unclamped_stage(self, done):
        """``ceil((g + 1) K / (T + 1)) - 1`` for ``g = done`` env steps (``K = buffer_stages``), the
        authors' stage before it is capped at ``K - 1``; integer arithmetic, so ``done`` may be a
        Python int or a traced int32."""
        return -((-(done + 1) * self.buffer_stages) // (self.total_steps + 1)) - 1

    def accumulation(self, done: jax.Array) -> jax.Array:
        """Minibatches whose actor gradients one actor step averages, for an update starting after
        ``done`` env steps (int32): ``2^stage`` with ``dynamic_batch``, else 1."""
        if not self.dynamic_batch:
            return jnp.ones((), jnp.int32)
        stage = jnp.minimum(self.buffer_stages - 1, self.unclamped_stage(jnp.asarray(done, jnp.int32)))
        return jnp.left_shift(jnp.int32(1), stage)

    @property
    def stage_updates(self) -> tuple[int, ...]:
        """Updates per buffer stage, from the authors' loop: with ``g`` env steps done, the
        update is in stage ``min(K - 1, unclamped_stage(g))`` and adds
        ``E * stage_rollout_steps(stage)`` steps; unlike their loop, an update that would go past
        ``total_steps`` is not made."""
        counts, done, k = [0] * self.buffer_stages, 0, self.buffer_stages
        while True:
            stage = min(k - 1, self.unclamped_stage(done))
            size = self.num_envs * self.stage_rollout_steps(stage)
            if done + size > self.total_steps:
                return tuple(counts)
            counts[stage] += 1
            done += size

    @property
    def num_updates(self) -> int:
        return sum(self.stage_updates)


@dataclasses.dataclass(frozen=True)
class SympolConfig(TreeConfig):
    """SYMPOL: GradTree actor, dynamic rollout buffer over ``buffer_stages`` stages (1: static),
    per-part actor learning rates and AdamW ``weight_decay`` (module docstring)."""

    ZOO: ClassVar[dict[str, dict[str, Any]]] = {
        "CartPole-v1": dict(num_envs=7, rollout_steps=64, num_epochs=7, ent_coef=0.2, vf_coef=0.5,
                            lr_split_values=2.22274485191996e-4, lr_split_logits=2.5528008432059508e-2,
                            lr_leaves=1.9530943718321373e-2, lr=1.3329992676131342e-3, normalize_advantages=False),
        "Acrobot-v1": dict(num_envs=8, rollout_steps=16, num_epochs=7, ent_coef=0.0, vf_coef=0.25,
                           lr_split_values=2.0085566411900057e-4, lr_split_logits=5.198040198477529e-2,
                           lr_leaves=5.371878728382642e-3, lr=3.547997953897775e-4, normalize_advantages=False),
        "MountainCar-v0": dict(num_envs=9, rollout_steps=16, num_epochs=6, gamma=0.95, gae_lambda=0.8, ent_coef=0.2,
                               vf_coef=0.75, lr_split_values=3.476933014461969e-4,
                               lr_split_logits=1.389227923335404e-4, lr_leaves=2.0166491255254617e-3,
                               lr=7.584969721345409e-4, normalize_advantages=False),
    }
    DEFAULTS: ClassVar[dict[str, Any]] = dict(
        COMMON_DEFAULTS, num_envs=8, rollout_steps=32, minibatch_size=64, num_epochs=5, ent_coef=0.01, vf_coef=0.5,
        lr=1e-3, lr_split_values=1e-3, lr_split_logits=1e-3, lr_leaves=1e-3, max_grad_norm=1000.0,
        normalize_advantages=True, depth=7, dynamic_buffer=True, reduce_lr=True,
    )

    lr_split_values: float | None = None
    lr_split_logits: float | None = None
    lr_leaves: float | None = None
    weight_decay: float = 1e-4

    def validate(self, spec=None) -> SympolConfig:
        super().validate(spec)
        for name in ("lr_split_values", "lr_split_logits", "lr_leaves"):
            check_float(name, getattr(self, name), 0.0, math.inf, low_open=True)
        check_float("weight_decay", self.weight_decay, 0.0, math.inf)
        return self


@dataclasses.dataclass(frozen=True)
class DSDTConfig(TreeConfig):
    """D-SDT: soft decision tree actor (entmax feature weights and splits at ``temperature``)
    with one Adam at ``actor_lr``; static rollouts, a growing actor batch (module docstring)."""

    ZOO: ClassVar[dict[str, dict[str, Any]]] = {
        "CartPole-v1": dict(depth=7, num_envs=15, rollout_steps=512, minibatch_size=128, num_epochs=4, ent_coef=0.0,
                            actor_lr=9.255e-4, lr=1.238e-4, max_grad_norm=0.1, normalize_advantages=True,
                            temperature=1.0, vf_coef=0.5, reduce_lr=False),
        "Acrobot-v1": dict(depth=6, num_envs=6, rollout_steps=128, minibatch_size=128, num_epochs=10, ent_coef=0.1,
                           actor_lr=1.6799276982439016e-3, lr=3.204461305956749e-4, max_grad_norm=0.1,
                           normalize_advantages=False, temperature=0.5, vf_coef=0.5, reduce_lr=False),
        "MountainCar-v0": dict(depth=8, num_envs=4, rollout_steps=128, minibatch_size=64, num_epochs=3, ent_coef=0.0,
                               gae_lambda=0.9, actor_lr=3.937312675632405e-3, lr=2.474020951866176e-3,
                               max_grad_norm=0.5, normalize_advantages=True, temperature=1.0, vf_coef=0.75,
                               reduce_lr=False),
    }
    DEFAULTS: ClassVar[dict[str, Any]] = dict(
        COMMON_DEFAULTS, num_envs=8, rollout_steps=256, minibatch_size=128, num_epochs=5, ent_coef=0.01, vf_coef=0.5,
        lr=1e-3, actor_lr=1e-3, max_grad_norm=0.5, normalize_advantages=True, depth=7, temperature=1.0,
        dynamic_buffer=False, reduce_lr=True,
    )

    actor_lr: float | None = None
    temperature: float | None = None

    def validate(self, spec=None) -> DSDTConfig:
        super().validate(spec)
        check_float("actor_lr", self.actor_lr, 0.0, math.inf, low_open=True)
        check_float("temperature", self.temperature, 0.0, math.inf, low_open=True)
        return self


@struct.dataclass
class TreeState(PPOState):
    """PPO's state plus the plateau schedule of the actor's learning rates: optax's
    ``reduce_on_plateau`` state (its ``scale`` multiplies every actor step), the ``eval_every``
    period of the last evaluation (int32) and the key of the evaluation episodes (the same
    episodes every time, as the authors evaluate on fixed seeds)."""

    plateau: ReduceLROnPlateauState
    last_eval: jax.Array
    eval_key: jax.Array


@dataclasses.dataclass(frozen=True)
class TreeTrainer(PPOTrainer):
    """PPO with a tree actor: subclasses give the actor (``actor_init``, ``log_probs``), the
    ``hard_tree`` it stands for, and the actor's optimizer (``actor_optimizer``).

    With ``reduce_lr`` (on, as in the authors' code), the actor's learning rates follow their
    plateau schedule: after the first update and after each update that starts in a new
    ``eval_every`` period of env steps, ``plateau_episodes`` greedy episodes of
    :meth:`plateau_greedy` are scored and their mean return is fed to optax's
    ``reduce_on_plateau(factor=plateau_factor, patience=plateau_patience)``. As the authors' code
    does, the return itself is fed, and that transformation takes its value as a loss: the rates
    halve after every ``plateau_patience`` evaluations that set no new *low*, so they decay while
    the return holds or rises. The critic's rate stays."""

    def hard_tree(self, actor_params) -> trees.HardTree:
        raise NotImplementedError

    @property
    def critic(self) -> MLP:
        """The value network, ReLU as the authors' critic (``mlp.py``), initialised as
        ``critic_init`` says (theirs: "lecun_normal", flax's default): obs [N, d] -> [N]."""
        return MLP(self.config.hidden, activation="relu", weight_init=self.config.critic_init)

    def actor_optimizer(self) -> optax.GradientTransformation:
        """The actor's optimizer of one averaged gradient."""
        raise NotImplementedError

    def critic_optimizer(self) -> optax.GradientTransformation:
        """The critic's AdamW at ``lr`` (the authors' critic where their config sets ``adamW``, as
        for SYMPOL), after the clipping of :meth:`optimizer`."""
        return optax.adamw(self.config.lr, eps=self.config.adam_eps)

    def plateau_greedy(self, actor_params, obs: jax.Array, mask: jax.Array | None) -> jax.Array:
        """The policy the plateau schedule scores: the hard tree's greedy actions [N]."""
        return trees.greedy(self.hard_tree(actor_params), obs, mask)

    @property
    def plateau(self) -> optax.GradientTransformationExtraArgs:
        c = self.config
        return reduce_on_plateau(factor=c.plateau_factor, patience=c.plateau_patience)

    def init(self, key: jax.Array) -> TreeState:
        key, eval_key = jax.random.split(key)
        state = super().init(key)
        fields = {f.name: getattr(state, f.name) for f in dataclasses.fields(state)}
        return TreeState(**fields, plateau=self.plateau.init(jnp.zeros(())), last_eval=jnp.zeros((), jnp.int32),
                         eval_key=eval_key)

    def update(self, state: TreeState, shape: RolloutShape | None = None):
        c, shape = self.config, shape or self.shape
        steps_before = self.steps_before(state, shape)
        state, metrics = super().update(state, shape)
        if not c.reduce_lr:
            return state, {**metrics, "lr_scale": state.plateau.scale}
        period = (steps_before // c.eval_every).astype(jnp.int32)
        due = (state.update == 1) | (period > state.last_eval)

        greedy = functools.partial(self.plateau_greedy, state.params[0])
        score = jnp.mean(evaluate(state.eval_key, self.env, self.env_params, greedy, c.plateau_episodes,
                                  episode_limit(self.env_params), self.masked, enabled=due))
        scored = self.plateau.update(updates=jnp.zeros(()), state=state.plateau, value=score)[1]
        plateau = jax.tree.map(lambda new, old: jnp.where(due, new, old), scored, state.plateau)
        score = jnp.where(due, score, jnp.nan)
        state = state.replace(plateau=plateau, last_eval=jnp.where(due, period, state.last_eval))
        return state, {**metrics, "lr_scale": plateau.scale, "plateau_return": score}

    def phases(self) -> tuple[Phase, ...]:
        """One phase per buffer stage with updates, of rollouts of ``stage_rollout_steps(k)`` per
        env; stages of one rollout length are one phase (one compilation: the batch's growth,
        :meth:`TreeConfig.accumulation`, is computed inside the update)."""
        c, out, first_update, first_steps = self.config, [], 0, 0
        for stage, updates in enumerate(c.stage_updates):
            if updates == 0:
                continue
            steps = c.stage_rollout_steps(stage)
            if out and out[-1].setting.rollout_steps == steps:
                out[-1] = out[-1]._replace(updates=out[-1].updates + updates)
            else:
                shape = RolloutShape(steps, (c.num_envs * steps) // self.minibatch_base, first_update, first_steps)
                out.append(Phase(updates, c.num_envs * steps, shape))
            first_update += updates
            first_steps += updates * c.num_envs * steps
        return tuple(out)

    @property
    def minibatch_base(self) -> int:
        """``minibatch_size``, halved until the first stage's rollout holds two (as the authors do)."""
        size = self.config.minibatch_size
        while self.config.steps_per_update // size < 2 and size > 1:
            size //= 2
        return size

    def optimizer(self, shape: RolloutShape | None = None, state: TreeState | None = None):
        """The actor's optimizer on gradients averaged over the update's
        :meth:`TreeConfig.accumulation` minibatches, its steps times the plateau scale of
        ``state``, and the critic's optimizer (:meth:`critic_optimizer`) stepping every
        minibatch, each on its own network. ``state`` None (init) builds the same structure."""
        c = self.config
        if state is None:
            accumulate, scale = jnp.ones((), jnp.int32), 1.0
        else:
            accumulate, scale = c.accumulation(self.steps_before(state, shape or self.shape)), state.plateau.scale
        actor = optax.chain(optax.MultiSteps(self.actor_optimizer(), lambda _: accumulate), optax.scale(scale))
        critic = optax.chain(optax.clip_by_global_norm(c.max_grad_norm), self.critic_optimizer())
        return optax.multi_transform({"actor": actor, "critic": critic},
                                     lambda params: (jax.tree.map(lambda _: "actor", params[0]),
                                                     jax.tree.map(lambda _: "critic", params[1])))

    def acting(self, actor_params, inputs):
        def act(key, obs, mask):
            logp = self.log_probs(actor_params, inputs(obs), mask)
            return jax.random.categorical(key, logp).astype(jnp.int32), logp

        return act

    def greedy(self, state, obs: jax.Array, mask: jax.Array | None = None) -> jax.Array:
        return trees.greedy(self.hard_tree(state.params[0]), obs, mask)

    def policy_json(self, state) -> dict:
        """The ``nsac-tree/1`` file of one seed's hard tree."""
        from nsac_jax.policies.tree_policy import TreePolicy, space_bounds

        bounds = space_bounds(self.env.observation_space(self.env_params))
        return TreePolicy.from_tree(self.hard_tree(state.params[0]), self.spec, bounds).to_dict()


@dataclasses.dataclass(frozen=True)
class SympolTrainer(TreeTrainer):
    def actor_init(self, key, obs):
        return trees.init_gradtree(key, self.config.depth, self.obs_dim, self.num_actions)

    def log_probs(self, actor_params, obs, mask=None):
        return jax.nn.log_softmax(masked_logits(trees.gradtree_logits(actor_params, obs), mask))

    def hard_tree(self, actor_params) -> trees.HardTree:
        return trees.gradtree_hard(actor_params)

    def actor_optimizer(self) -> optax.GradientTransformation:
        """Clipped, then Adam on split values and AdamW on split logits and leaves."""
        c = self.config
        parts = optax.multi_transform(
            {"split_values": optax.adam(c.lr_split_values),
             "split_logits": optax.adamw(c.lr_split_logits, weight_decay=c.weight_decay),
             "leaf_logits": optax.adamw(c.lr_leaves, weight_decay=c.weight_decay)},
            _gradtree_labels)
        return optax.chain(optax.clip_by_global_norm(c.max_grad_norm), parts)


@dataclasses.dataclass(frozen=True)
class DSDTTrainer(TreeTrainer):
    def actor_init(self, key, obs):
        return trees.init_soft_tree(key, self.config.depth, self.obs_dim, self.num_actions)

    def log_probs(self, actor_params, obs, mask=None):
        return jax.nn.log_softmax(masked_logits(trees.soft_tree_logits(actor_params, obs, self.config.temperature),
                                                mask))

    def hard_tree(self, actor_params) -> trees.HardTree:
        return trees.crisp_soft_tree(actor_params, self.config.temperature)

    def actor_optimizer(self) -> optax.GradientTransformation:
        c = self.config
        return optax.chain(optax.clip_by_global_norm(c.max_grad_norm), optax.adam(c.actor_lr, eps=c.adam_eps))

    def critic_optimizer(self) -> optax.GradientTransformation:
        """Adam at ``lr``: their D-SDT configs set ``adamW`` false, which gives their critic Adam."""
        return optax.adam(self.config.lr, eps=self.config.adam_eps)

    def plateau_greedy(self, actor_params, obs: jax.Array, mask: jax.Array | None) -> jax.Array:
        """The soft tree's greedy actions [N]: the authors' plateau scores the soft tree, not its
        discretisation."""
        return jnp.argmax(self.log_probs(actor_params, obs, mask), axis=-1).astype(jnp.int32)


def _gradtree_labels(params):
    """Each leaf's GradTree part (the key of its params dict), wherever the dict sits in ``params``."""
    return jax.tree_util.tree_map_with_path(lambda path, _: next(p.key for p in reversed(path) if hasattr(p, "key")),
                                            params)


def make_sympol_trainer(config: SympolConfig) -> SympolTrainer:
    return build_learner(SympolTrainer, SympolConfig, config)


def make_dsdt_trainer(config: DSDTConfig) -> DSDTTrainer:
    return build_learner(DSDTTrainer, DSDTConfig, config)


def make_sympol_train(config: SympolConfig):
    """``train(key) -> TrainResult``, to ``jit``/``vmap`` over seeds."""
    return train_function(make_sympol_trainer(config))


def make_dsdt_train(config: DSDTConfig):
    """``train(key) -> TrainResult``, to ``jit``/``vmap`` over seeds."""
    return train_function(make_dsdt_trainer(config))
