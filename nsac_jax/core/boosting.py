"""One boosting step on padded rule ensembles: add a rule by OGB, or replace the weakest one.

``boost_step`` is shared by the supervised learner and the NSAC actor. For every action's
ensemble it picks a slot (the first free one; once full, the used rule with the smallest
``|w|``), removes what is there (the other rules keep the weights of the previous ensemble's
refit on the batch), searches a new rule by OGB on the gradient of the loss at that reduced
ensemble, inserts it and refits all weights fully correctively. (The reduced ensemble is not
refit before the search: the search projects the gradient off the span of the rules that stay,
which for the squared loss with uniform sample weights makes the refit change nothing it sees,
and for the others changes it in a direction the removed rule, the weakest, barely moved; the
grown ensemble is refit anyway. That refit was a third per step and cost 18% of a CartPole
update at 8 seeds; without it the classic-control targets still hold at 10 seeds: README, the
classic-control table and "Throughput".) While the
ensemble still has free slots the result is kept; once full (rule replacement, Shalev-Shwartz et
al. 2010) it is kept only if the regularised loss is below that of the previous ensemble refit
on the same batch (and, where the caller gives one, meets its ``replacement_allowed`` condition),
the previous ensemble being returned otherwise. No value-dependent Python branching: the step is
jittable and vmappable.

**Shared rule basis** (``SearchConfig.shared``): one set of ``K`` rules serves every action,
``f(x) = W q(x)`` with ``W [A, K]``. It is held in the same ``RuleEnsemble [A, K, C]`` with the
same rule in slot ``k`` of every action (and the same ``rule_mask``), so evaluation, sampling,
policy files and the canonical form need nothing new; only this step knows it. The step
computes the rule outputs once ([n, 1, K], from action 0's row), picks one slot for all actions
(the first free one, else the rule with the smallest ``||W[:, k]||``), searches one rule by the
multi-output objective ``||G_perp^T q|| / (||q_perp|| + eps)`` over the gradient columns
``G [n, A]`` (``ogb``), writes it into that slot of every action and refits ``W`` by Newton steps
(``refit``, shared outputs).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from nsac_jax.core import ogb, refit
from nsac_jax.core.propositions import Propositions
from nsac_jax.core.rules import RuleEnsemble, rule_outputs


@dataclasses.dataclass(frozen=True)
class SearchConfig:
    """Static settings of the rule search and the refit.

    search: a name in ``ogb.SEARCHES`` ("greedy", "beam"); beam_width: conjunctions kept per
    depth (beam only);
    eps: the objective's ``|g_perp . q| / (||q_perp|| + eps)``; reg: L2 penalty ``(reg/2)||w||^2``;
    newton_steps: damped Newton steps per refit; replacement: swap rules once full;
    grow_only: the caller guarantees a free slot in every ensemble (a supervised fit), so the step
    only searches, inserts and refits once; shared: one rule basis for every action (the
    ensemble then holds the same rules in every action's row; module docstring); fixed_slots:
    the first ``fixed_slots`` slots of every action are never replaced (their weights are still
    refit), e.g. the NSAC actor's intercept in slot 0.
    """

    search: str = "greedy"
    beam_width: int = 4
    eps: float = 1e-4
    reg: float = 1.0
    newton_steps: int = 3
    replacement: bool = True
    grow_only: bool = False
    shared: bool = False
    fixed_slots: int = 0


@struct.dataclass
class Batch:
    """Data of one boosting step: x [n, d], targets (pytree, leading n), sample_weight [n], the
    candidate propositions (None where no rule is searched on it, e.g. a refit or a KL measure),
    and ``candidates`` = ``ogb.candidate_extents(x, props)`` where the caller built it once for
    several steps or searches (else each search builds it)."""

    x: jax.Array
    targets: Any
    sample_weight: jax.Array
    props: Propositions | None
    candidates: ogb.CandidateExtents | None = None


def select_slots(ensemble: RuleEnsemble, shared: bool = False, fixed_slots: int = 0) -> tuple[jax.Array, jax.Array]:
    """Per action the slot to fill: first free one, else the weakest used rule (smallest ``|w|``;
    ``shared``: smallest ``||W[:, k]||``, the same slot for every action) outside the first
    ``fixed_slots`` slots. -> ([A], full [A])."""
    free = ~ensemble.rule_mask
    full = ~jnp.any(free, axis=-1)
    first_free = jnp.argmax(free, axis=-1)
    strength = jnp.abs(ensemble.weights)
    if shared:
        strength = jnp.broadcast_to(jnp.sqrt(jnp.sum(strength**2, axis=0)), strength.shape)
    replaceable = ensemble.rule_mask & (jnp.arange(ensemble.num_rules) >= fixed_slots)
    weakest = jnp.argmin(jnp.where(replaceable, strength, jnp.inf), axis=-1)
    return jnp.where(full, weakest, first_free).astype(jnp.int32), full


def set_rule(
    ensemble: RuleEnsemble, action: jax.Array, slot: jax.Array, conj: ogb.Conjunction, used: jax.Array
) -> RuleEnsemble:
    """Write ``conj`` (fields [C]) into slot ``(action, slot)`` with weight 0; ``used`` sets its mask."""
    return ensemble.replace(
        features=ensemble.features.at[action, slot].set(conj.features),
        thresholds=ensemble.thresholds.at[action, slot].set(conj.thresholds.astype(ensemble.thresholds.dtype)),
        signs=ensemble.signs.at[action, slot].set(conj.signs.astype(ensemble.signs.dtype)),
        cond_mask=ensemble.cond_mask.at[action, slot].set(conj.cond_mask),
        weights=ensemble.weights.at[action, slot].set(0.0),
        rule_mask=ensemble.rule_mask.at[action, slot].set(used),
    )


def outputs_for(ensemble: RuleEnsemble, x: jax.Array, shared: bool) -> jax.Array:
    """Rule outputs as the refit takes them: [n, A, K], or ``shared`` [n, 1, K] (action 0's row,
    the same rules as every other row)."""
    rows = jax.tree.map(lambda leaf: leaf[:1], ensemble) if shared else ensemble
    return rule_outputs(rows, x).astype(x.dtype)


def slot_outputs(outputs: jax.Array, ensemble: RuleEnsemble, x: jax.Array, actions: jax.Array, slots: jax.Array,
                 shared: bool) -> jax.Array:
    """``outputs_for(ensemble, x, shared)`` from the outputs of an ensemble that differs from
    ``ensemble`` only in the rules in ``slots`` [A] (one per action in ``actions`` [A]; ``shared``:
    the same slot everywhere): only those columns are evaluated, the same way."""
    rows = jax.tree.map(lambda leaf: leaf[actions, slots][:, None], ensemble)  # one rule per action: [A, 1, C]
    column = rule_outputs(rows, x)[:, :, 0].astype(outputs.dtype)  # [n, A]
    if shared:
        return outputs.at[:, 0, slots[0]].set(column[:, 0])
    return outputs.at[:, actions, slots].set(column)


def refit_weights(ensemble: RuleEnsemble, batch: Batch, sample_loss, cfg: SearchConfig,
                  outputs: jax.Array | None = None) -> RuleEnsemble:
    """Fully corrective Newton refit of every used rule's weight on the batch (the rules stay);
    ``outputs``: ``outputs_for(ensemble, batch.x, cfg.shared)`` where the caller has them."""
    outputs = outputs_for(ensemble, batch.x, cfg.shared) if outputs is None else outputs
    weights = refit.newton_refit(
        ensemble.weights.astype(batch.x.dtype), ensemble.rule_mask, outputs, sample_loss,
        batch.targets, batch.sample_weight, cfg.reg, cfg.newton_steps,
    )
    return ensemble.replace(weights=weights.astype(ensemble.weights.dtype))


def ensemble_loss(ensemble: RuleEnsemble, batch: Batch, sample_loss, reg: float, shared: bool = False,
                  outputs: jax.Array | None = None) -> jax.Array:
    """Regularised loss of an ensemble on a batch (``outputs`` as in ``refit_weights``)."""
    outputs = outputs_for(ensemble, batch.x, shared) if outputs is None else outputs
    return refit.total_loss(
        ensemble.weights.astype(batch.x.dtype), ensemble.rule_mask, outputs, sample_loss,
        batch.targets, batch.sample_weight, reg,
    )


def score_gradient(ensemble: RuleEnsemble, batch: Batch, sample_loss, shared: bool = False,
                   outputs: jax.Array | None = None) -> jax.Array:
    """Per-sample gradient of the loss w.r.t. each action's score: [n, A] (``outputs`` as in ``refit_weights``)."""
    outputs = outputs_for(ensemble, batch.x, shared) if outputs is None else outputs
    scores = refit.scores(outputs, jnp.where(ensemble.rule_mask, ensemble.weights, 0.0).astype(outputs.dtype))
    return jax.vmap(refit.score_gradient(sample_loss))(scores, batch.targets) * batch.sample_weight[:, None]


def search_rules(ensemble: RuleEnsemble, batch: Batch, grad: jax.Array, cfg: SearchConfig,
                 outputs: jax.Array | None = None) -> ogb.Conjunction:
    """OGB search for every action at once. grad [n, A] -> Conjunction with [A, C] fields: one
    rule per action, or (``cfg.shared``) one rule for the gradient columns of all actions, the
    same in every row (``outputs`` as in ``refit_weights``)."""
    outputs = outputs_for(ensemble, batch.x, cfg.shared) if outputs is None else outputs  # [n, A, K] or [n, 1, K]

    def search(outputs_a, mask_a, g_a):
        """g_a [n] (one action) or [n, A] (all actions, shared basis)."""
        basis = ogb.orthonormal_basis(outputs_a, mask_a, batch.sample_weight)
        keep = (batch.sample_weight > 0).astype(g_a.dtype)
        g_perp = ogb.project_off(basis, g_a * (keep if g_a.ndim == 1 else keep[:, None]))
        problem = ogb.SearchProblem(batch.x, g_perp, basis, batch.sample_weight, batch.props, cfg.eps,
                                    ensemble.max_conditions, cfg.beam_width, batch.candidates)
        return ogb.SEARCHES[cfg.search](problem)

    if cfg.shared:
        conj = search(outputs[:, 0], ensemble.rule_mask[0], grad)
        return jax.tree.map(lambda leaf: jnp.broadcast_to(leaf, (ensemble.num_actions, *leaf.shape)), conj)
    return jax.vmap(search, in_axes=(1, 0, 1))(outputs, ensemble.rule_mask, grad)


@struct.dataclass
class StepInfo:
    """What a boosting step did: loss [], full [A], accepted [], rule scores [A], and the rule
    outputs on the batch (``outputs_for``: [n, A, K] or [n, 1, K]) of the ensemble ``boost_step``
    returned (a caller that changes only weights after it, as the KL backtracking, keeps them valid)."""

    loss: jax.Array
    full: jax.Array
    accepted: jax.Array
    score: jax.Array
    outputs: jax.Array


def refit_step(ensemble: RuleEnsemble, batch: Batch, sample_loss, cfg: SearchConfig,
               outputs: jax.Array | None = None) -> tuple[RuleEnsemble, StepInfo]:
    """The boosting step without a rule search: the rules kept, every used weight refit (what a
    full ensemble's step returns when its replacement is refused). ``outputs`` as in
    ``refit_weights``. -> (ensemble, StepInfo: nothing accepted, rule scores -inf)."""
    outputs = outputs_for(ensemble, batch.x, cfg.shared) if outputs is None else outputs
    refit_ensemble = refit_weights(ensemble, batch, sample_loss, cfg, outputs)
    _, full = select_slots(ensemble, cfg.shared, cfg.fixed_slots)
    loss = ensemble_loss(refit_ensemble, batch, sample_loss, cfg.reg, cfg.shared, outputs)
    scores = jnp.full(ensemble.num_actions, -jnp.inf, batch.x.dtype)
    return refit_ensemble, StepInfo(loss, full, jnp.zeros((), bool), scores, outputs)


def boost_step(ensemble: RuleEnsemble, batch: Batch, sample_loss, cfg: SearchConfig,
               replacement_allowed=None, outputs: jax.Array | None = None) -> tuple[RuleEnsemble, StepInfo]:
    """Add (or, once full, replace) one rule per action and refit; see the module docstring.

    ``replacement_allowed``: optional ``RuleEnsemble -> bool []``, a further condition a replacement
    must meet to be kept (the NSAC actor's bound on the KL to the rollout policy); growth into
    free slots is always kept. ``outputs``: ``ensemble``'s rule outputs on the batch where the
    caller has them (a fit's previous step, ``StepInfo.outputs``). The rule outputs of the
    step's other ensembles are those with the changed slots' columns evaluated again."""
    actions = jnp.arange(ensemble.num_actions)
    slots, full = select_slots(ensemble, cfg.shared, cfg.fixed_slots)
    outputs = outputs_for(ensemble, batch.x, cfg.shared) if outputs is None else outputs

    def grow(base, base_outputs):
        """OGB-search one rule per action (or one shared rule) on ``base``, put it into ``slots`` and
        refit. -> (ensemble, its rule outputs, the conjunctions)."""
        grad = score_gradient(base, batch, sample_loss, cfg.shared, base_outputs)
        conj = search_rules(base, batch, grad, cfg, base_outputs)
        grown = set_rule(base, actions, slots, conj, jnp.isfinite(conj.score))
        grown_outputs = slot_outputs(base_outputs, grown, batch.x, actions, slots, cfg.shared)
        return refit_weights(grown, batch, sample_loss, cfg, grown_outputs), grown_outputs, conj

    if cfg.grow_only:
        grown, grown_outputs, conj = grow(ensemble, outputs)
        return grown, StepInfo(ensemble_loss(grown, batch, sample_loss, cfg.reg, cfg.shared, grown_outputs), full,
                               jnp.ones((), bool), conj.score, grown_outputs)
    previous, previous_info = refit_step(ensemble, batch, sample_loss, cfg, outputs)
    unused = ogb.Conjunction(
        ensemble.features[actions, slots], ensemble.thresholds[actions, slots],
        ensemble.signs[actions, slots], jnp.zeros_like(ensemble.cond_mask[actions, slots]),
        jnp.zeros(ensemble.num_actions),
    )
    reduced = set_rule(previous, actions, slots, unused, jnp.zeros_like(full))  # not refit: module docstring
    reduced_outputs = slot_outputs(outputs, reduced, batch.x, actions, slots, cfg.shared)
    grown, grown_outputs, conj = grow(reduced, reduced_outputs)
    previous_loss = previous_info.loss
    grown_loss = ensemble_loss(grown, batch, sample_loss, cfg.reg, cfg.shared, grown_outputs)
    replacing = jnp.any(full)
    allowed = cfg.replacement | ~replacing
    better = grown_loss < previous_loss
    if replacement_allowed is not None:
        better = better & replacement_allowed(grown)
    accepted = allowed & ((~replacing) | better)
    result = jax.tree.map(lambda g, p: jnp.where(accepted, g, p), grown, previous)
    info = StepInfo(jnp.where(accepted, grown_loss, previous_loss), full, accepted, conj.score,
                    jnp.where(accepted, grown_outputs, outputs))
    return result, info


def boost_steps(ensemble: RuleEnsemble, batch: Batch, sample_loss, cfg: SearchConfig, num_steps: int,
                measure=None) -> tuple[RuleEnsemble, Any]:
    """``num_steps`` boosting steps on one batch in one ``lax.scan`` (a supervised or imitation
    fit: ``cfg.grow_only``), the rule outputs carried from step to step (``StepInfo.outputs``),
    so each step evaluates only the columns it changes. ``measure(ensemble, outputs) -> pytree``,
    if given, is taken after every step. -> (ensemble, the measures stacked [num_steps, ...])."""

    def step(carry, _):
        ens, outputs = carry
        ens, info = boost_step(ens, batch, sample_loss, cfg, outputs=outputs)
        return (ens, info.outputs), None if measure is None else measure(ens, info.outputs)

    carry = (ensemble, outputs_for(ensemble, batch.x, cfg.shared))
    (ensemble, _), measured = jax.lax.scan(step, carry, None, length=num_steps)
    return ensemble, measured
