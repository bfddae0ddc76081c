"""``NSACConfig``: the immutable, eagerly validated configuration of an NSAC training run."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, ClassVar

from nsac_jax.core.ogb import SEARCHES
from nsac_jax.learning.cyclic import PERIODS, cyclic_features
from nsac_jax.learning.defaults import PRESETS
from nsac_jax.util.configfields import (
    ConfigBase,
    check_action_mask,
    check_bool,
    check_choice,
    check_env,
    check_float,
    check_hidden,
    check_int,
    omit_at_default,
)

ADVANTAGES = ("gae", "td0")
RULE_BASES = ("per_action", "shared")
STEP_VALIDATIONS = ("off", "halves", "next")


@dataclasses.dataclass(frozen=True)
class NSACConfig(ConfigBase):
    """Everything that defines a training run (defaults tuned on CartPole-v1; see README).

    Fields defaulting to ``None`` take the env's preset (:data:`nsac_jax.learning.defaults.PRESETS`),
    else ``DEFAULTS``, at construction (:class:`~nsac_jax.util.configfields.ConfigBase`), so
    ``NSACConfig(env="MountainCar-v0")`` has MountainCar's settings; an explicit value wins.

    Rollouts: ``num_envs`` environments x ``rollout_steps`` steps per update, for
    ``total_steps`` env steps per seed. Advantages: ``advantage`` "gae" (with ``gae_lambda``)
    or "td0" (the paper's TD error), discount ``gamma``, optionally normalised per batch.
    Critic: MLP with ``critic_hidden`` units (inputs normalised by running statistics when
    ``normalize_critic_obs``; with ``critic_cyclic_time`` also the sin/cos of the env's hour, day
    and month features, :mod:`nsac_jax.learning.cyclic`), Adam at ``critic_lr``, ``critic_epochs`` passes of
    ``critic_minibatches`` minibatches per update. Actor: ``num_rules`` rules per action of at most
    ``max_conditions`` conditions (``rule_basis`` "per_action", the paper's, or "shared": one set
    of ``num_rules`` rules for all actions, each with a weight per action, ``f(s) = W q(s)``), thresholds at ``num_thresholds`` batch quantiles per feature,
    ``search`` "greedy" or "beam" (``beam_width``), ``newton_steps`` damped Newton steps on the
    actor loss with L2 penalty ``actor_reg`` and KL penalty ``kl_coef`` to the rollout policy (the
    trust region), entropy bonus ``entropy_coef``, ``replacement`` of the weakest rule once full;
    ``search_every`` > 1: once the ensembles are full (after the first updates, one rule per action
    each), a rule is searched (a replacement tried) on every ``search_every``-th update only, and
    the updates between refit the weights alone (backtracked into ``anchor_kl``, and into
    ``max_kl`` with ``max_kl_refit``), which skips the search, its thresholds and one of its two
    refits there (not with ``step_validation`` "next", whose kept proposals alternate with
    discarded ones and could all miss the updates due);
    ``actor_exclude`` names observation features the rules may not test (the critic still sees them).
    ``intercept``: slot 0 of every action holds the rule "always" from the start and is never
    replaced, so every action has a bias (one of its ``num_rules``); without it a state no rule
    covers has every logit 0, and the greedy choice falls to action 0 (lowest index on ties).
    Exploration: ``count_bonus`` > 0 adds ``count_bonus / sqrt(n)`` to the reward the critic
    learns, ``n`` the running count of the reached state's cell (``count_bin`` wide per feature,
    of the features ``count_features`` names, all when empty; hashed into ``count_buckets``
    buckets; :mod:`nsac_jax.learning.exploration`); with ``count_actions`` it counts (state,
    action) pairs instead and pays ``count_bonus / sqrt(n(s, a))`` to the transition taking
    ``a`` in ``s``. ``count_bonus_decay_from`` < 1 anneals the bonus: full for that fraction of
    the updates, then linearly down to 0 at the last (``exploration.bonus_scale``; 1, the default,
    keeps it constant).
    ``stagger_envs``: before training, env ``i`` of ``num_envs`` takes ``i/num_envs`` of an episode
    of random actions (:func:`nsac_jax.learning.rollout.stagger`, not counted in ``total_steps``),
    so one rollout spans the episode (for HVAC: every season) instead of one date.
    ``warm_start_steps`` env steps of neural A2C (MLP actor, lr ``warm_start_lr``) first;
    or ``init_policy``, a rule-policy file (for this env, or one with the same feature and action
    names, e.g. from ``nsac imitate``), whose rules start the actor instead of the empty ensemble.
    ``critic_warmup_steps`` env steps (after any warm start) in which only the critic learns: the
    starting rule actor (the ``init_policy``'s rules, else none) collects the rollouts unchanged,
    so the actor's first step is taken on a critic of that actor rather than an untrained one.
    ``action_mask`` (envs whose spec ``has_action_mask``): illegal actions get logit ``-inf`` in
    sampling, log-probabilities, the actor loss (policy gradient, KL, entropy) and the greedy choice.
    ``kl_target > 0`` adapts the KL coefficient per seed as PPO's adaptive-KL variant
    (``kl_coef`` is its start, :mod:`nsac_jax.learning.adaptive`): doubled after an update whose KL
    to the rollout policy exceeds 1.5 x ``kl_target``, halved after one below ``kl_target`` / 1.5.
    ``max_kl > 0`` bounds rule replacement as TRPO bounds a step: a replacement is kept only if the
    batch's mean KL(rollout policy || new policy) is at most ``max_kl`` (besides lowering the loss),
    so one swapped rule cannot undo a good policy; growth into free slots and refits are not bounded,
    unless ``max_kl_refit``: then their weight step is backtracked (halved toward the rollout
    policy's weights) until its batch KL is at most ``max_kl`` too (no effect while ``max_kl`` is 0).
    ``step_validation`` checks each actor step on data it was not fitted to and keeps, of the step
    scaled by 1, 1/2, ..., 2^-8, the one with the largest importance-weighted gain
    ``mean((pi_new / pi_old - 1) A)`` there (with ``max_kl``, only among those within ``max_kl``
    there too), or none (the rollout policy kept) unless that gain is positive and more than
    ``step_validation_z`` standard errors (from per-env stretches of steps). "halves": fitted to
    half of each rollout's envs, checked on the other half (the halves swap every update);
    "next": fitted to the whole rollout, checked on the next rollout, which the unchanged policy
    collects (an accepted step is not followed by a new one on that rollout, whose data is then
    off-policy; so at most every other update changes the policy). A rule search on a noisy batch
    fits its noise; this keeps only steps that improve on data they were not fitted to. "halves"
    needs the halves to be independent (staggered envs); "next" does not.
    ``trust_states > 0`` (with ``max_kl``): every bound on the KL to the rollout policy (replacement,
    ``max_kl_refit``, ``step_validation``) also holds on a uniform sample of that many of the
    states seen so far (:mod:`nsac_jax.learning.reservoir`): a rule fitted to this rollout's
    season may not change the policy much where earlier rollouts went.
    ``anchor_kl > 0`` bounds the distance to the start policy (the actor after ``init_policy``,
    warm start and critic warm-up; the uniform policy without them): a step is kept, backtracked
    or validated only where the mean KL(start policy || new policy) on the rollout's states (and,
    with ``trust_states``, on the reservoir's) stays at most ``anchor_kl``, or, where new states
    put the rollout policy itself further than that from the start, does not grow. Per-step bounds
    (``max_kl``) let many small steps add up to a far move; this one holds however many steps
    are taken, so a fine-tune of a controller cannot leave it behind.
    ``greedy_eval_every > 0``: after each update that crosses a multiple of that many env steps,
    ``greedy_eval_episodes`` greedy episodes of the current rules are scored (keys of their own:
    training is the same with or without them) and their mean is ``curves.csv``'s
    ``greedy_return`` (empty in the other rows); ``return_mean`` is the sampled training policy's.
    Not on host-callback envs (``sinergym:``), whose evaluation episodes would run in (and reset)
    the training workers.
    """

    DEFAULTS: ClassVar[dict[str, Any]] = {"total_steps": 500_000, "gamma": 0.99, "normalize_critic_obs": False,
                                          "entropy_coef": 0.0, "count_bonus": 0.0, "count_bin": 1.0, "stagger_envs": False,
                                          "max_kl": 0.0, "max_kl_refit": False, "max_conditions": 3,
                                          "count_actions": False, "trust_states": 0}
    ENV_DEFAULTS: ClassVar[dict[str, dict[str, Any]]] = PRESETS

    env: str = "CartPole-v1"
    num_rules: int = 12
    max_conditions: int | None = None
    rule_basis: str = "per_action"
    num_envs: int = 8
    rollout_steps: int = 128
    total_steps: int | None = None
    gamma: float | None = None
    gae_lambda: float = 0.95
    advantage: str = "gae"
    normalize_advantages: bool = True
    normalize_critic_obs: bool | None = None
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
    entropy_coef: float | None = None
    replacement: bool = True
    search_every: int = omit_at_default(1)
    ogb_eps: float = 1e-4
    warm_start_steps: int = 0
    warm_start_lr: float = 7e-4
    actor_exclude: tuple[str, ...] = ()
    action_mask: bool = False
    count_bonus: float | None = None
    count_bin: float | None = None
    count_buckets: int = 2**16
    count_features: tuple[str, ...] = ()
    count_actions: bool | None = None
    count_bonus_decay_from: float = omit_at_default(1.0)
    intercept: bool = False
    kl_target: float = 0.0
    max_kl: float | None = None
    max_kl_refit: bool | None = None
    init_policy: str = ""
    critic_warmup_steps: int = 0
    stagger_envs: bool | None = None
    critic_cyclic_time: bool = False
    step_validation: str = "off"
    step_validation_z: float = 0.0
    trust_states: int | None = None
    anchor_kl: float = 0.0
    greedy_eval_every: int = omit_at_default(0)
    greedy_eval_episodes: int = omit_at_default(5)

    @property
    def warm_start_updates(self) -> int:
        return self.warm_start_steps // self.steps_per_update

    @property
    def critic_warmup_updates(self) -> int:
        return self.critic_warmup_steps // self.steps_per_update

    @property
    def pretrain_steps(self) -> int:
        """Env steps per seed before the first boosting step (warm start, then critic warm-up)."""
        return self.warm_start_steps + self.critic_warmup_steps

    def validate(self, spec=None) -> NSACConfig:
        """Raise ``ValueError`` naming the first bad field and its allowed range; returns self.

        ``spec`` (the env's ``envs.EnvSpec``) adds the checks that depend on the env: at most two
        conditions per feature, ``actor_exclude`` names among its features."""
        obs_dim = None if spec is None else spec.obs_dim
        for name in ("num_rules", "max_conditions", "num_envs", "rollout_steps", "total_steps",
                     "critic_epochs", "critic_minibatches", "num_thresholds", "beam_width", "newton_steps"):
            check_int(name, getattr(self, name), 1)
        check_int("warm_start_steps", self.warm_start_steps, 0)
        check_int("critic_warmup_steps", self.critic_warmup_steps, 0)
        check_int("greedy_eval_every", self.greedy_eval_every, 0)
        check_int("search_every", self.search_every, 1, 10_000)
        check_int("greedy_eval_episodes", self.greedy_eval_episodes, 1, 10_000)
        if self.num_rules > 256:
            raise ValueError(f"num_rules: expected an integer in [1, 256], got {self.num_rules}")
        if obs_dim is not None and self.max_conditions > max(obs_dim, 1) * 2:
            raise ValueError(
                f"max_conditions: expected an integer in [1, {2 * obs_dim}] for an env with {obs_dim} "
                f"features (two bounds per feature), got {self.max_conditions}"
            )
        for name, low, high in (("gamma", 0.0, 1.0), ("gae_lambda", 0.0, 1.0)):
            check_float(name, getattr(self, name), low, high)
        for name in ("critic_lr", "warm_start_lr", "ogb_eps"):
            check_float(name, getattr(self, name), 0.0, math.inf, low_open=True)
        check_int("count_buckets", self.count_buckets, 1, 2**26)
        check_float("count_bin", self.count_bin, 0.0, math.inf, low_open=True)
        for name in ("actor_reg", "kl_coef", "entropy_coef", "kl_target", "max_kl", "count_bonus", "step_validation_z",
                     "anchor_kl"):
            check_float(name, getattr(self, name), 0.0, math.inf)
        check_float("count_bonus_decay_from", self.count_bonus_decay_from, 0.0, 1.0)
        check_choice("advantage", self.advantage, ADVANTAGES)
        check_choice("search", self.search, tuple(SEARCHES))
        check_choice("rule_basis", self.rule_basis, RULE_BASES)
        check_hidden("critic_hidden", self.critic_hidden)
        for name in ("normalize_advantages", "normalize_critic_obs", "replacement", "critic_cyclic_time", "stagger_envs",
                     "max_kl_refit", "count_actions", "intercept"):
            check_bool(name, getattr(self, name))
        if self.intercept and self.num_rules < 2:
            raise ValueError(f"intercept: takes one of the num_rules slots; expected num_rules >= 2, got {self.num_rules}")
        check_choice("step_validation", self.step_validation, STEP_VALIDATIONS)
        if self.search_every > 1 and self.step_validation == "next":
            raise ValueError("search_every: expected 1 with step_validation \"next\", which discards the proposal of "
                             "every update that takes the previous one, so the searches due could all be discarded; "
                             f"got {self.search_every}")
        check_int("trust_states", self.trust_states, 0, 2**20)
        if self.trust_states and not (self.max_kl or self.anchor_kl):
            raise ValueError("trust_states: bounds the KL to the rollout or start policy on past states; set max_kl > 0 "
                             "or anchor_kl > 0 with it, or trust_states = 0")
        if self.step_validation == "halves" and (self.num_envs < 2 or self.num_envs % 2):
            raise ValueError("step_validation: \"halves\" fits the step on half of the envs and checks it on the other "
                             f"half; expected an even num_envs >= 2, got {self.num_envs}")
        if self.intercept and self.init_policy:
            raise ValueError("intercept: the actor starts from init_policy's rules; give one or the other")
        if self.count_bonus_decay_from < 1 and not self.count_bonus:
            raise ValueError("count_bonus_decay_from: anneals the count bonus; set count_bonus > 0 with it, or "
                             "count_bonus_decay_from = 1")
        if self.count_actions and not self.count_bonus:
            raise ValueError("count_actions: counts (state, action) pairs for the count bonus; set count_bonus > 0 with it, "
                             "or count_actions = false")
        check_env(self.env)
        check_action_mask(self.action_mask, spec)
        if self.greedy_eval_episodes != 5 and not self.greedy_eval_every:
            raise ValueError("greedy_eval_episodes: the episodes of greedy_eval_every's evaluations; set "
                             "greedy_eval_every > 0 with it, or leave greedy_eval_episodes at 5")
        if self.greedy_eval_every and spec is not None and spec.host_bound:
            raise ValueError(f"greedy_eval_every: expected 0 for {spec.id}, whose envs step through a host callback: "
                             "its evaluation episodes would reset the training workers")
        self._check_feature_names("actor_exclude", spec)
        self._check_feature_names("count_features", spec)
        if self.critic_cyclic_time and spec is not None and not cyclic_features(spec.feature_names):
            raise ValueError(f"critic_cyclic_time: {spec.id} has none of the features {', '.join(PERIODS)}")
        if self.init_policy:
            self.load_init_policy(spec)
        if self.num_envs * self.rollout_steps < self.critic_minibatches:
            raise ValueError(
                f"critic_minibatches: expected at most num_envs * rollout_steps = "
                f"{self.num_envs * self.rollout_steps}, got {self.critic_minibatches}"
            )
        if self.warm_start_steps >= self.total_steps:
            raise ValueError(
                f"warm_start_steps: expected fewer than total_steps = {self.total_steps}, got {self.warm_start_steps}"
            )
        if self.pretrain_steps >= self.total_steps:
            raise ValueError(
                f"critic_warmup_steps: expected fewer than total_steps - warm_start_steps = "
                f"{self.total_steps - self.warm_start_steps}, got {self.critic_warmup_steps}"
            )
        return self

    def load_init_policy(self, spec=None):
        """The ``init_policy`` file as a ``RulePolicy``; ``ValueError`` naming ``init_policy`` when
        it cannot be read, is for an env with other feature or action names than ``spec``'s, has
        more rules per action or conditions per rule than ``num_rules``/``max_conditions``, or
        ``warm_start_steps`` is set too (both would start the actor)."""
        from nsac_jax.policies.policy import PolicyFormatError, RulePolicy, same_names

        if not isinstance(self.init_policy, str):
            raise ValueError(f"init_policy: expected a policy file path, got {self.init_policy!r}")
        try:
            policy = RulePolicy.load(self.init_policy)
        except PolicyFormatError as e:
            raise ValueError(f"init_policy: {e}") from None
        if spec is not None and not same_names(policy, spec):
            raise ValueError(f"init_policy: the policy is for {policy.env!r}, not for {spec.id!r} "
                             "(different observation or action names)")
        rules = max(len(a) for a in policy.actions)
        conditions = max([len(r.conditions) for a in policy.actions for r in a] + [0])
        if rules > self.num_rules or conditions > self.max_conditions:
            raise ValueError(f"init_policy: {self.init_policy} has up to {rules} rules per action of up to {conditions} "
                             f"conditions; num_rules = {self.num_rules} and max_conditions = {self.max_conditions} "
                             "must hold them")
        if self.warm_start_steps:
            raise ValueError("init_policy: cannot be combined with warm_start_steps (both start the actor)")
        return policy

    def _check_feature_names(self, field: str, spec) -> None:
        names = getattr(self, field)
        if not isinstance(names, tuple) or not all(isinstance(n, str) for n in names) or len(set(names)) < len(names):
            raise ValueError(f"{field}: expected a tuple of distinct feature names (a list in TOML), got {names!r}")
        if spec is None:
            return
        unknown = [n for n in names if n not in spec.feature_names]
        if unknown:
            raise ValueError(
                f"{field}: {unknown} are not features of {spec.id}; its features: {', '.join(spec.feature_names)}"
            )
        if field == "actor_exclude" and len(names) == spec.obs_dim:
            raise ValueError(f"actor_exclude: excludes all {spec.obs_dim} features of {spec.id}; the rules need one")

