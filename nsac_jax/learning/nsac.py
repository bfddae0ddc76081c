"""NSAC training: a neural critic and a rule-ensemble actor in one compiled ``lax.scan``.

``make_train(config) -> train(key) -> TrainResult``; ``jax.vmap(train)`` runs many seeds. One
update: roll out ``E`` envs for ``S`` steps with the rule actor's softmax policy; advantages by
GAE(lambda) or TD(0); a few epochs of Adam on the critic's squared error; then one boosting step
of the actor (add one rule per action while the ensembles have free slots, else try replacing the
weakest), the weights refit by damped Newton steps on
``-mean(A_i log pi(a_i|s_i)) + kl_coef * mean KL(pi_old || pi) - entropy_coef * H + (reg/2)||w||^2``.
With ``count_bonus`` the critic learns the reward plus a count-based exploration bonus.
The KL penalty to the rollout policy is the trust region that keeps the refit stable.
With ``step_validation`` a step is kept only where it gains on data it was not fitted to
(:func:`validated_step`); with ``trust_states`` the KL bounds also hold on a reservoir of the
states seen so far (:mod:`nsac_jax.learning.reservoir`); with ``anchor_kl`` every step stays
within that KL of the policy the actor started from (:class:`KLBound`); with ``search_every``
> 1 a rule is searched on every N-th update once the ensembles are full, the refit alone between
(``Trainer.search_due``, a ``lax.cond`` on the unbatched update index ``run`` passes).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from nsac_jax.core import boosting, ogb, propositions, refit
from nsac_jax.core.rules import (
    RuleEnsemble,
    empty_ensemble,
    entropy,
    greedy_actions,
    log_probs,
    masked_logits,
    outputs_to_logits,
    pad_ensemble,
    rule_outputs,
    sample_actions,
    zero_where_illegal,
)
from nsac_jax.learning import advantages as adv_lib
from nsac_jax.learning.adaptive import adapt_kl_coef
from nsac_jax.learning.config import NSACConfig
from nsac_jax.learning.cyclic import cyclic_encoding
from nsac_jax.learning.evaluate import episode_limit, evaluate
from nsac_jax.learning.exploration import bonus_scale, count_bonus
from nsac_jax.learning.networks import MLP, fit_minibatches, normalize_advantages, value_loss
from nsac_jax.learning.normalize import RunningStats, init_stats, normalize, update_stats
from nsac_jax.learning.protocol import Learner, build_learner, train_function
from nsac_jax.learning.reservoir import StateReservoir, add_states, init_reservoir, trust_batch
from nsac_jax.learning.rollout import EnvRunner, collect, recent_return, reset_runner, stagger
from nsac_jax.learning.warm_start import critic_warmup, warm_start


def rules_changed(old: RuleEnsemble, new: RuleEnsemble) -> jax.Array:
    """[A, K] bool: slots whose rule was added, removed or replaced (its conditions differ)."""
    conditions_differ = jnp.any((old.features != new.features) | (old.thresholds != new.thresholds)
                                | (old.signs != new.signs) | (old.cond_mask != new.cond_mask), axis=-1)
    return (old.rule_mask != new.rule_mask) | (new.rule_mask & conditions_differ)


def batch_kl(batch: boosting.Batch, ensemble: RuleEnsemble, outputs: jax.Array | None = None) -> jax.Array:
    """[] mean over the boosting batch's states (weighted by its ``sample_weight``, uniform in a
    rollout's batch) of KL(rollout policy || ``ensemble``'s policy), over legal actions (the batch's targets hold the rollout log-probs [n, A] and masks [n, A]).
    ``outputs``: ``rule_outputs(ensemble, batch.x)`` [n, A, K] where the caller has them (the
    same rules under many weights), else computed here."""
    _, _, old_logp, mask = batch.targets
    if outputs is None:
        outputs = rule_outputs(ensemble, batch.x)
    new_logp = jax.nn.log_softmax(masked_logits(outputs_to_logits(ensemble, outputs), mask), axis=-1)
    per_state = jnp.sum(jnp.exp(old_logp) * (zero_where_illegal(old_logp, mask) - zero_where_illegal(new_logp, mask)),
                        axis=-1)
    return jnp.sum(batch.sample_weight * per_state)


def surrogate_terms(batch: boosting.Batch, ensemble: RuleEnsemble, outputs: jax.Array | None = None) -> jax.Array:
    """[n] the per-state terms ``(pi(a_i|s_i) / pi_old(a_i|s_i) - 1) A_i`` of the importance-
    weighted gain of ``ensemble``'s policy over the rollout policy (batch targets: actions [n],
    advantages [n], rollout log-probs [n, A], legal actions [n, A]); their mean is, to first order
    in the step, the change of the expected advantage. ``outputs`` as in :func:`batch_kl`."""
    action, adv, old_logp, mask = batch.targets
    if outputs is None:
        outputs = rule_outputs(ensemble, batch.x)
    new_logp = jax.nn.log_softmax(masked_logits(outputs_to_logits(ensemble, outputs), mask), axis=-1)
    taken = jnp.arange(action.shape[0])
    return (jnp.exp(new_logp[taken, action] - old_logp[taken, action]) - 1.0) * adv


def surrogate_gain(batch: boosting.Batch, ensemble: RuleEnsemble) -> jax.Array:
    """[] the mean of :func:`surrogate_terms`."""
    return jnp.mean(surrogate_terms(batch, ensemble))


def standard_error(terms: jax.Array, num_envs: int, blocks: int = 4) -> jax.Array:
    """[] the standard error of the mean of ``terms [S * num_envs]`` (step-major, as a rollout
    flattens): from the means of ``blocks`` contiguous stretches of steps per env (at most S), so
    that the correlation of neighbouring steps' advantages is inside a block, not between."""
    steps = terms.shape[0] // num_envs
    blocks = min(blocks, steps)
    per_env = terms.reshape(steps, num_envs)[: steps // blocks * blocks]
    means = per_env.reshape(blocks, steps // blocks, num_envs).mean(axis=1).ravel()
    return jnp.std(means, ddof=1) / jnp.sqrt(means.size)


BACKTRACK_HALVINGS = 8


class KLBound(NamedTuple):
    """A bound on a step: :func:`batch_kl` on ``batch`` (whose targets' old log-probs are the
    policy the KL is measured from) at most ``limit``."""

    batch: boosting.Batch
    limit: float | jax.Array


def validated_step(held_out: boosting.Batch, old: RuleEnsemble, new: RuleEnsemble, num_envs: int, z: float,
                   bounds: tuple[KLBound, ...] = ()):
    """The step ``old -> new`` (fitted elsewhere) scaled by the ``t`` in 1, 1/2, ...,
    2^-BACKTRACK_HALVINGS with the largest :func:`surrogate_terms` mean on ``held_out`` (a rollout
    of ``num_envs`` envs): weights ``w_old + t (w_new - w_old)`` of ``new``'s rules (``w_old`` 0 in
    a slot ``new`` grew into); a step that replaced a rule of ``old`` only at ``t = 1`` (a smaller
    ``t`` would not lie between the two policies); only a ``t`` within every one of ``bounds``
    (e.g. ``max_kl`` on ``held_out`` and on past states: a step bounded on the states it was
    fitted to can move the policy far on others); or ``old`` itself unless the gain is positive
    and exceeds ``z`` times its :func:`standard_error`. -> (ensemble, t [] (0: old kept), gain [])."""
    steps = 0.5 ** jnp.arange(BACKTRACK_HALVINGS + 1, dtype=new.weights.dtype)
    changed = rules_changed(old, new)
    w_old = jnp.where(old.rule_mask & ~changed, old.weights, 0.0)
    weights = w_old + steps[:, None, None] * (new.weights - w_old)  # [T, A, K]
    outputs = rule_outputs(new, held_out.x)
    terms = jax.vmap(lambda w: surrogate_terms(held_out, new.replace(weights=w), outputs))(weights)  # [T, n]
    allowed = ~(jnp.any(old.rule_mask & changed) & (steps < 1))
    if bounds:
        allowed &= within_kl(bounds, new, weights, (held_out.x, outputs))
    gains = jnp.where(allowed, jnp.mean(terms, axis=1), -jnp.inf)
    best = jnp.argmax(gains)
    keep_old = ~((gains[best] > 0) & (gains[best] > z * standard_error(terms[best], num_envs)))
    chosen = jax.tree.map(lambda o, n: jnp.where(keep_old, o, n), old, new.replace(weights=weights[best]))
    return chosen, jnp.where(keep_old, 0.0, steps[best]), jnp.where(keep_old, 0.0, gains[best])


def within_kl(bounds: tuple[KLBound, ...], ensemble: RuleEnsemble, weights: jax.Array,
              known: tuple[jax.Array, jax.Array] | None = None) -> jax.Array:
    """[T] bool: whether ``ensemble``'s rules under each of the weights ``[T, A, K]`` are within
    every one of ``bounds``. The rule outputs are computed once per distinct state array (bounds
    to the rollout and to the start policy share their states); ``known``: (states, their rule
    outputs) where the caller has them."""
    outputs_of = {} if known is None else {id(known[0]): known[1]}
    ok = jnp.ones(weights.shape[0], bool)
    for batch, limit in bounds:
        if id(batch.x) not in outputs_of:
            outputs_of[id(batch.x)] = rule_outputs(ensemble, batch.x)
        outputs = outputs_of[id(batch.x)]
        ok &= jax.vmap(lambda w, b=batch, o=outputs: batch_kl(b, ensemble.replace(weights=w), o))(weights) <= limit
    return ok


def backtrack_into_kl(bounds: tuple[KLBound, ...], old: RuleEnsemble, new: RuleEnsemble) -> jax.Array:
    """TRPO's backtracking for a step that keeps the rules of ``old`` (a refit) or adds rules in
    its free slots (growth): the weights ``w_old + t (w_new - w_old)`` [A, K] of ``new``'s rules
    for the largest ``t`` in 1, 1/2, ..., 2^-BACKTRACK_HALVINGS within every one of ``bounds``,
    else ``t = 0``: the rollout policy itself (a free slot's old weight being 0), which every
    bound is made to hold for (see ``Trainer.kl_bounds``)."""
    steps = jnp.append(0.5 ** jnp.arange(BACKTRACK_HALVINGS + 1, dtype=new.weights.dtype), 0.0)
    w_old = jnp.where(old.rule_mask, old.weights, 0.0)
    weights = w_old + steps[:, None, None] * (new.weights - w_old)  # [T, A, K]
    within = within_kl(bounds, new, weights).at[-1].set(True)
    return weights[jnp.argmax(within)]


def from_policy(batch: boosting.Batch, policy: RuleEnsemble) -> boosting.Batch:
    """``batch`` with ``policy``'s log-probs [n, A] as its old ones, so that :func:`batch_kl`
    measures KL(``policy`` || new policy) on its states."""
    action, adv, _, mask = batch.targets
    return batch.replace(targets=(action, adv, log_probs(policy, batch.x, mask), mask))


def policy_gradient_loss(kl_coef: float, entropy_coef: float) -> refit.DifferentiatedLoss:
    """Per-sample actor loss on the scores ``F [A]``; target = (action, advantage,
    old_log_probs [A], mask [A] bool). Illegal actions have logit ``-inf``: they are outside the
    softmax, the KL and the entropy, so the loss's gradient (the functional gradient) and
    Hessian in their scores are 0, and finite even with one legal action.

    Its derivatives in closed form (what the Newton refit uses; tests check them against
    autodiff), with ``p`` the policy, ``e_a`` the taken action, ``p_old`` the rollout policy
    (mass ``s = sum p_old`` over legal actions), ``C = diag(p) - p p^T`` and ``u = log p + H``:
    gradient ``-adv (e_a - p) + kl_coef (s p - p_old) + entropy_coef p u``; Hessian
    ``(adv + kl_coef s) C - entropy_coef D2H`` with ``D2H = -diag(p u) + (p u) p^T + p (p u)^T - C``
    the entropy's Hessian (illegal actions have ``p = 0``: zero rows and columns)."""

    def sample_loss(score, target):
        action, advantage, old_log_probs, mask = target
        logp = jax.nn.log_softmax(masked_logits(score, mask))
        old, new = zero_where_illegal(old_log_probs, mask), zero_where_illegal(logp, mask)
        kl = jnp.sum(jnp.exp(old_log_probs) * (old - new))
        return -advantage * new[action] + kl_coef * kl - entropy_coef * entropy(logp, mask)

    def derivatives(score, target):
        action, advantage, old_log_probs, mask = target
        logp = jax.nn.log_softmax(masked_logits(score, mask))
        p, p_old = jnp.exp(logp), jnp.exp(old_log_probs)
        mass = jnp.sum(p_old)
        pu = p * (zero_where_illegal(logp, mask) + entropy(logp, mask))  # [A]
        grad = -advantage * (jax.nn.one_hot(action, score.shape[-1], dtype=score.dtype) - p) \
            + kl_coef * (mass * p - p_old) + entropy_coef * pu
        cov = jnp.diag(p) - jnp.outer(p, p)
        entropy_hessian = -jnp.diag(pu) + jnp.outer(pu, p) + jnp.outer(p, pu) - cov
        return grad, (advantage + kl_coef * mass) * cov - entropy_coef * entropy_hessian

    return refit.DifferentiatedLoss(sample_loss, derivatives)


@struct.dataclass
class TrainState:
    """Everything a training run carries from one update to the next."""

    runner: EnvRunner
    ensemble: RuleEnsemble
    critic_params: Any
    critic_opt_state: Any
    obs_stats: RunningStats
    visit_counts: jax.Array  # [count_buckets] (1 when count_bonus == 0): visits per cell (count_actions: per pair)
    kl_coef: jax.Array  # [] the KL coefficient of the next update (adapted when kl_target > 0)
    key: jax.Array
    update: jax.Array
    reservoir: StateReservoir | None = None  # trust_states > 0 only: a uniform sample of the states seen
    # step_validation "next" only (else None): the step fitted to the last rollout, checked on this one
    proposal: RuleEnsemble | None = None
    has_proposal: jax.Array | None = None  # [] bool
    anchor: RuleEnsemble | None = None  # anchor_kl > 0 only: the actor as it started (after any warm-up)


@dataclasses.dataclass(frozen=True)
class Trainer(Learner):
    """The pieces of a training run for one ``NSACConfig``; every method is a pure, jittable function."""

    @property
    def critic(self) -> MLP:
        return MLP(self.config.critic_hidden)

    @property
    def optimizer(self) -> optax.GradientTransformation:
        return optax.adam(self.config.critic_lr)

    @property
    def search(self) -> boosting.SearchConfig:
        c = self.config
        return boosting.SearchConfig(
            search=c.search, beam_width=c.beam_width, eps=c.ogb_eps, reg=c.actor_reg,
            newton_steps=c.newton_steps, replacement=c.replacement, shared=c.rule_basis == "shared",
            fixed_slots=int(c.intercept),
        )

    @property
    def rule_features(self) -> np.ndarray:
        """[d] bool: the features rules may test (all but ``config.actor_exclude``)."""
        return np.array([name not in self.config.actor_exclude for name in self.spec.feature_names])

    @property
    def count_columns(self) -> np.ndarray:
        """Indices of the features ``config.count_features`` names (the count bonus's cells)."""
        return np.array([self.spec.feature_names.index(name) for name in self.config.count_features])

    def initial_ensemble(self) -> RuleEnsemble:
        """[A, K, C]: the ``init_policy``'s rules in the config's slots, else the empty ensemble,
        with ``intercept`` the rule "always" (no conditions, weight 0) in slot 0 of every action
        (constants, also when ``init`` is traced: the file is read on the host)."""
        c = self.config
        if not c.init_policy:
            empty = empty_ensemble(self.num_actions, c.num_rules, c.max_conditions)
            return empty.replace(rule_mask=empty.rule_mask.at[:, 0].set(True)) if c.intercept else empty
        with jax.ensure_compile_time_eval():
            return pad_ensemble(c.load_init_policy(self.spec).ensemble, c.num_rules, c.max_conditions)

    def init(self, key: jax.Array) -> TrainState:
        c = self.config
        env_key, critic_key, key = jax.random.split(key, 3)
        runner = reset_runner(env_key, self.env, self.env_params, c.num_envs, self.masked)
        if c.stagger_envs:
            runner = stagger(jax.random.fold_in(env_key, 1), self.env, self.env_params, runner,
                             episode_limit(self.env_params))
        critic_params = self.critic.init(critic_key, self.critic_inputs(init_stats(self.obs_dim), runner.obs))
        state = TrainState(
            runner=runner,
            ensemble=self.initial_ensemble(),
            critic_params=critic_params,
            critic_opt_state=self.optimizer.init(critic_params),
            obs_stats=init_stats(self.obs_dim),
            visit_counts=jnp.zeros(c.count_buckets if c.count_bonus > 0 else 1, jnp.float32),
            kl_coef=jnp.asarray(c.kl_coef, jnp.float32),
            key=key,
            update=jnp.zeros((), jnp.int32),
        )
        if c.step_validation == "next":
            state = state.replace(proposal=state.ensemble, has_proposal=jnp.zeros((), bool))
        if c.trust_states > 0:
            state = state.replace(reservoir=init_reservoir(c.trust_states, self.obs_dim, self.num_actions))
        if c.warm_start_updates > 0:
            state = warm_start(self, state)
        if c.critic_warmup_updates > 0:
            state = critic_warmup(self, state)
        if c.anchor_kl > 0:
            state = state.replace(anchor=state.ensemble)
        return state

    def critic_inputs(self, stats: RunningStats, obs: jax.Array) -> jax.Array:
        """The critic's input for observations ``obs [..., d]``: normalised by ``stats`` when
        ``normalize_critic_obs``, then with ``critic_cyclic_time`` the sin/cos encoding of the
        raw periodic features appended -> [..., d (+ 2m)]."""
        c = self.config
        inputs = normalize(stats, obs) if c.normalize_critic_obs else obs
        if c.critic_cyclic_time:
            inputs = jnp.concatenate([inputs, cyclic_encoding(obs, self.spec.feature_names)], axis=-1)
        return inputs

    def critic_update(self, key, state: TrainState, traj):
        """Advantages from the current critic, then the critic's epochs. -> (advantages [S, E], state, loss).

        With ``normalize_critic_obs`` the critic sees observations normalised by running statistics
        (updated with this rollout first); the rule actor always sees raw observations."""
        c = self.config
        if c.normalize_critic_obs:
            state = state.replace(obs_stats=update_stats(state.obs_stats, traj.obs))
        obs, next_obs = self.critic_inputs(state.obs_stats, traj.obs), self.critic_inputs(state.obs_stats, traj.next_obs)
        values = self.critic.apply(state.critic_params, obs)
        next_values = self.critic.apply(state.critic_params, next_obs)
        adv, targets = adv_lib.advantages(
            c.advantage, values, next_values, traj.reward, traj.terminated, traj.done, c.gamma, c.gae_lambda
        )
        data = (obs.reshape(-1, obs.shape[-1]), targets.reshape(-1))
        params, opt_state, loss = fit_minibatches(
            key, state.critic_params, state.critic_opt_state, self.optimizer, value_loss(self.critic),
            data, c.critic_epochs, c.critic_minibatches,
        )
        return adv, state.replace(critic_params=params, critic_opt_state=opt_state), loss

    def rollout(self, key: jax.Array, state: TrainState):
        """``rollout_steps`` steps of every env with the current rules, the count bonus (if any)
        added to the rewards, the states offered to the reservoir (if any). -> (runner,
        Transition [S, E], env rewards [S, E], state)."""
        c = self.config
        ensemble = state.ensemble

        def act(k, obs, mask):
            mask = self.legal(mask)
            return sample_actions(k, ensemble, obs, mask), log_probs(ensemble, obs, mask)

        runner, traj = collect(key, self.env, self.env_params, state.runner, act, c.rollout_steps)
        env_reward = traj.reward
        if c.count_bonus > 0:   # reached states, or (state, action) pairs with count_actions
            counted = traj.obs if c.count_actions else traj.next_obs
            counted = counted[..., self.count_columns] if c.count_features else counted
            coef = c.count_bonus * bonus_scale(state.update, c.num_updates, c.count_bonus_decay_from)
            counts, bonus = count_bonus(state.visit_counts, counted, coef, c.count_bin,
                                        traj.action if c.count_actions else None)
            traj, state = traj.replace(reward=env_reward + bonus), state.replace(visit_counts=counts)
        if state.reservoir is not None:   # this rollout's states join the past ones the KL bound holds on
            legal = self.legal(traj.mask.reshape(-1, self.num_actions))
            state = state.replace(reservoir=add_states(
                jax.random.fold_in(key, 1), state.reservoir, traj.obs.reshape(-1, self.obs_dim),
                jnp.ones((c.steps_per_update, self.num_actions), bool) if legal is None else legal))
        return runner, traj, env_reward, state

    def actor_batch(self, traj, adv: jax.Array) -> boosting.Batch:
        """The boosting step's data: the rollout's n = S * E states x [n, d], targets (actions
        [n], advantages [n] (normalised if ``normalize_advantages``), behaviour log-probs [n, A],
        legal actions [n, A]) and uniform weights; no propositions (``search_batch`` adds them
        where a rule is searched)."""
        c = self.config
        n = adv.size
        adv = adv.reshape(n)
        if c.normalize_advantages:
            adv = normalize_advantages(adv)
        x = traj.obs.reshape(n, self.obs_dim)
        mask = self.legal(traj.mask.reshape(n, self.num_actions))
        return boosting.Batch(
            x, (traj.action.reshape(n), adv, traj.log_probs.reshape(n, self.num_actions), mask),
            jnp.full(n, 1.0 / n, jnp.float32), None,
        )

    def search_batch(self, batch: boosting.Batch) -> boosting.Batch:
        """``batch`` with what a rule search needs: ``num_thresholds`` per-feature quantile
        thresholds of its states (the features the rules may test) and the candidate
        propositions' extents on them ([d * T * 2, n])."""
        props = propositions.restrict(propositions.quantile_thresholds(batch.x, self.config.num_thresholds),
                                      self.rule_features)
        return batch.replace(props=props, candidates=ogb.candidate_extents(batch.x, props))

    def actor_loss(self, state: TrainState):
        """The per-sample policy-gradient loss with this update's KL coefficient (adaptive or fixed)."""
        c = self.config
        return policy_gradient_loss(state.kl_coef if c.kl_target > 0 else c.kl_coef, c.entropy_coef)

    def split_batches(self, traj, adv: jax.Array, update: jax.Array) -> tuple[boosting.Batch, boosting.Batch]:
        """``step_validation``'s two boosting batches of one rollout (traj and adv ``[S, E]``): the
        envs' first and second halves, swapped on odd updates -> (fit batch, held-out batch)."""
        half = self.config.num_envs // 2

        def halves(v):
            swapped = jnp.concatenate([v[:, half:], v[:, :half]], axis=1)
            v = jnp.where(update % 2 == 1, swapped, v)
            return v[:, :half], v[:, half:]

        (adv_fit, adv_out) = halves(adv)
        fit, held_out = (jax.tree.map(lambda v, side=side: halves(v)[side], traj) for side in (0, 1))
        return self.actor_batch(fit, adv_fit), self.actor_batch(held_out, adv_out)

    def kl_bounds(self, state: TrainState, batch: boosting.Batch) -> tuple[tuple[KLBound, ...], tuple[KLBound, ...]]:
        """The bounds on a step measured on ``batch``: (``max_kl`` to the rollout policy on
        ``batch`` and, with ``trust_states``, on the reservoir of past states; ``anchor_kl`` to the
        start policy on the same batches, or, where the rollout policy is further than that from
        it on their states (new states: earlier steps were bounded on others), no further than the
        rollout policy), each empty where its limit is 0."""
        c = self.config
        batches = (batch,) if state.reservoir is None else (batch, trust_batch(state.reservoir, state.ensemble))
        rollout = tuple(KLBound(b, c.max_kl) for b in batches) if c.max_kl > 0 else ()
        anchor = tuple(KLBound(a, jnp.maximum(c.anchor_kl, batch_kl(a, state.ensemble)))
                       for a in (from_policy(b, state.anchor) for b in batches)) if c.anchor_kl > 0 else ()
        return rollout, anchor

    def actor_step(self, state: TrainState, batch: boosting.Batch,
                   search_due: jax.Array | None = None) -> tuple[RuleEnsemble, boosting.StepInfo]:
        """The actor's boosting step on ``batch``: one rule per action added (or the weakest
        replaced) and every weight refit; a replacement kept only within every KL bound, a refit
        or growth backtracked into ``anchor_kl`` and, with ``max_kl_refit``, into ``max_kl``.
        ``search_due`` (bool [], ``search_every`` > 1): where False, no rule is searched and the
        step is the refit alone, as when a replacement is refused (``lax.cond``: only one branch
        runs where the flag is not batched, see ``run``); None: always search."""
        c = self.config
        rollout, anchor = self.kl_bounds(state, batch)
        bounds = rollout + anchor
        bounded = (lambda grown: jnp.all(jnp.stack([batch_kl(b, grown) <= limit for b, limit in bounds]))) \
            if bounds else None
        loss = self.actor_loss(state)

        def searched():
            return boosting.boost_step(state.ensemble, self.search_batch(batch), loss, self.search, bounded)

        if search_due is None:
            ensemble, info = searched()
        else:
            ensemble, info = jax.lax.cond(
                search_due, searched, lambda: boosting.refit_step(state.ensemble, batch, loss, self.search))
        backtracked_into = (rollout if c.max_kl_refit else ()) + anchor
        if backtracked_into:   # a kept replacement is within every bound already
            replaced = info.accepted & jnp.any(info.full)
            backtracked = backtrack_into_kl(backtracked_into, state.ensemble, ensemble)
            ensemble = ensemble.replace(weights=jnp.where(replaced, ensemble.weights, backtracked))
            info = info.replace(loss=boosting.ensemble_loss(ensemble, batch, loss, self.search.reg,
                                                            self.search.shared, info.outputs))   # the same rules
        return ensemble, info

    def actor_update(self, state: TrainState, traj, adv: jax.Array, search_due: jax.Array | None = None):
        """The actor's step on one rollout (traj, adv ``[S, E]``; ``search_due`` as in ``actor_step``), as
        ``step_validation`` says:
        "off" on the whole batch; "halves" fitted on one half of the envs and validated on the
        other; "next" the last update's proposal validated on this rollout and, unless it is
        taken, a new proposal fitted to it. -> (state with the new ensemble (and proposal),
        StepInfo, the batch the step is measured on (the validation batch where validated),
        {"step_scale", "validation_gain"} where validated else {})."""
        c = self.config
        if c.step_validation == "off":
            batch = self.actor_batch(traj, adv)
            ensemble, info = self.actor_step(state, batch, search_due)
            return state.replace(ensemble=ensemble), info, batch, {}
        if c.step_validation == "halves":
            fit, batch = self.split_batches(traj, adv, state.update)
            proposal, info = self.actor_step(state, fit, search_due)
            ensemble, scale, gain = validated_step(batch, state.ensemble, proposal, c.num_envs // 2,
                                                   c.step_validation_z, sum(self.kl_bounds(state, batch), ()))
        else:
            batch = fit = self.actor_batch(traj, adv)
            checked, scale, gain = validated_step(batch, state.ensemble, state.proposal, c.num_envs,
                                                  c.step_validation_z, sum(self.kl_bounds(state, batch), ()))
            scale, gain = jnp.where(state.has_proposal, scale, 0.0), jnp.where(state.has_proposal, gain, 0.0)
            taken = scale > 0
            ensemble = jax.tree.map(lambda a, b: jnp.where(taken, a, b), checked, state.ensemble)
            proposal, info = self.actor_step(state, batch, search_due)   # discarded when a step is taken: off-policy
            state = state.replace(proposal=proposal, has_proposal=~taken)
        info = info.replace(loss=boosting.ensemble_loss(ensemble, fit, self.actor_loss(state), self.search.reg,
                                                        self.search.shared))
        return state.replace(ensemble=ensemble), info, batch, {"step_scale": scale, "validation_gain": gain}

    @property
    def growth_updates(self) -> int:
        """Updates in which the initial ensemble's free slots fill (one rule per action each, as
        long as every search finds one): the most free slots of any action (static)."""
        with jax.ensure_compile_time_eval():
            used = np.asarray(self.initial_ensemble().rule_mask).sum(axis=-1)
        return int(self.config.num_rules - used.min())

    def search_due(self, index: jax.Array) -> jax.Array | None:
        """Whether update ``index`` (counted from 0 after any warm-up) searches a rule: every one of
        the first ``growth_updates``, then every ``search_every``-th (bool []); None (always) when
        ``search_every`` is 1."""
        every = self.config.search_every
        if every == 1:
            return None
        grown = self.growth_updates
        return (index < grown) | ((index - grown) % every == 0)

    def run(self, state: TrainState, num_updates: int, setting=None, first_update=None):
        """``num_updates`` updates in one scan; ``first_update`` (see ``Learner.run``) gives each its
        index unbatched, so that with ``search_every`` > 1 the updates without a search skip it also
        under ``vmap`` (from the batched ``state.update`` both branches would run)."""
        if first_update is None or self.config.search_every == 1:
            return super().run(state, num_updates, setting)
        indices = first_update + jnp.arange(num_updates, dtype=jnp.int32)
        return jax.lax.scan(lambda s, index: self.update(s, setting, index), state, indices)

    def update(self, state: TrainState, _=None,
               index: jax.Array | None = None) -> tuple[TrainState, dict[str, jax.Array]]:
        """One update: rollout, advantages and critic epochs, one boosting step of the actor (with
        ``search_every`` > 1 on some updates only the refit) and, with ``greedy_eval_every``, the
        greedy evaluation when it is due. ``index``: this update's index where the caller has it
        unbatched (``run``); else ``state.update``, the same number."""
        c = self.config
        key, rollout_key, critic_key = jax.random.split(state.key, 3)
        runner, traj, env_reward, state = self.rollout(rollout_key, state)
        adv, state, critic_loss = self.critic_update(critic_key, state, traj)
        old = state.ensemble
        search_due = self.search_due(state.update if index is None else index)
        state, info, batch, validation = self.actor_update(state, traj, adv, search_due)
        ensemble = state.ensemble
        # the step's rule outputs on the batch where they are the ensemble's, [n, A, K] (not validated, not shared)
        known = info.outputs if c.step_validation == "off" and not self.search.shared else None
        n, kl, (_, _, old_logp, mask) = c.steps_per_update, batch_kl(batch, ensemble, known), batch.targets
        metrics = {
            "env_steps": (state.update + 1 + c.warm_start_updates + c.critic_warmup_updates) * n,
            "return_mean": recent_return(runner),
            "value_loss": critic_loss,
            "reward_max": jnp.max(env_reward),
            "entropy": jnp.mean(entropy(old_logp, mask)),
            "kl": kl,
            "kl_coef": state.kl_coef,
            "actor_loss": info.loss,
            "rules": jnp.sum(self.distinct(ensemble.rule_mask)),
            "rules_changed": jnp.sum(self.distinct(rules_changed(old, ensemble))),
            # validated: whether the step taken replaced a rule (the boosting step's own may be refused)
            "replacement_accepted": info.accepted & jnp.any(info.full) if c.step_validation == "off"
            else jnp.any(old.rule_mask & rules_changed(old, ensemble)),
            "finite": jnp.all(jnp.isfinite(traj.obs)) & jnp.all(jnp.isfinite(traj.reward))
            & jnp.isfinite(critic_loss) & jnp.all(jnp.isfinite(ensemble.weights))
            & jnp.all(jnp.isfinite(ensemble.thresholds)),
            **validation,
        }
        if c.anchor_kl > 0:   # the largest of the KLs to the start policy that anchor_kl bounds
            metrics["anchor_kl"] = jnp.max(jnp.stack([batch_kl(b, ensemble) for b, _ in self.kl_bounds(state, batch)[1]]))
        if c.greedy_eval_every > 0:
            metrics["greedy_return"] = self.periodic_greedy_return(state, metrics["env_steps"] - n)
        kl_coef = adapt_kl_coef(state.kl_coef, kl, c.kl_target) if c.kl_target > 0 else state.kl_coef
        state = state.replace(runner=runner, key=key, update=state.update + 1, kl_coef=kl_coef)
        return state, metrics

    def periodic_greedy_return(self, state: TrainState, steps_before: jax.Array) -> jax.Array:
        """Mean return [] of ``greedy_eval_episodes`` greedy episodes of ``state``'s rules if this
        update crossed a multiple of ``greedy_eval_every`` env steps, else NaN (and no env step
        taken, also under ``vmap``). Their keys are folded from the update's key, which training
        does not use again, so the run is the same with or without them."""
        c = self.config
        steps_after = steps_before + c.steps_per_update
        due = steps_after // c.greedy_eval_every > steps_before // c.greedy_eval_every
        returns = evaluate(jax.random.fold_in(state.key, 0x6E5AC), self.env, self.env_params,
                           functools.partial(self.greedy, state), c.greedy_eval_episodes,
                           episode_limit(self.env_params), self.masked, enabled=due)
        return jnp.where(due, jnp.mean(returns), jnp.nan)

    def distinct(self, per_slot: jax.Array) -> jax.Array:
        """A per-slot array [A, K] restricted to distinct rules: all of it, or with a shared rule
        basis (every action's row holds the same rules) action 0's row [1, K]."""
        return per_slot[:1] if self.search.shared else per_slot

    def greedy(self, state: TrainState, obs: jax.Array, mask: jax.Array | None = None) -> jax.Array:
        """Greedy (legal) actions of the trained policy: obs [M, d], mask [M, A] -> [M]."""
        return greedy_actions(state.ensemble, obs, mask)

    def sample(self, state: TrainState, key: jax.Array, obs: jax.Array, mask: jax.Array | None = None) -> jax.Array:
        """Actions drawn from the rule policy's softmax: obs [M, d], mask [M, A] -> [M]."""
        return sample_actions(key, state.ensemble, obs, mask)

    def policy_json(self, state: TrainState) -> dict:
        """The policy file of one seed's state: ``nsac-policy/1``, or with a shared rule basis
        ``nsac-policy/2`` (each rule once, with its weight vector ``W[:, k]``)."""
        from nsac_jax.policies.policy import RulePolicy

        if self.search.shared:
            return RulePolicy.from_shared_ensemble(state.ensemble, self.spec, self.masked).to_dict()
        return RulePolicy.from_ensemble(state.ensemble, self.spec, self.masked).to_dict()


def make_trainer(config: NSACConfig) -> Trainer:
    """Validate ``config`` (raises ``ValueError`` naming the bad field) and build its Trainer."""
    return build_learner(Trainer, NSACConfig, config)


def make_train(config: NSACConfig):
    """``train(key) -> TrainResult``: the whole run as one pure function, to ``jit``/``vmap``."""
    return train_function(make_trainer(config))
