"""Pruning with refit: a smaller rule policy whose greedy return stays within a bound.

Start from the policy's exact canonical form (``RulePolicy.canonical``). Repeatedly:

1. among the remaining rules, take the one whose removal changes the fewest greedy decisions
   (against the original policy's) on states the original policy visits (ties: the rule with most
   parameters first);
2. remove it and refit the remaining weights (keeping which actions each rule weighs) to the
   original policy's probabilities on those states: damped Newton on the cross-entropy
   (``core.refit.newton_refit``, the distillation machinery of the supervised learner); where
   the removal without the refit changes no more of those states' greedy decisions than the
   refit does, the remaining weights stay as they were instead (a refit to a near-deterministic
   policy's probabilities on a sample moves greedy decisions off the sample: on HVAC every
   refitted removal failed the bound, while removals without it took a fine-tuned 5-zone policy
   from 378 parameters to 13 at the same return);
3. measure the greedy return, by rollouts, or exactly where the env has an exact return
   (``EnvSpec.has_exact_return``: Blackjack's dynamic programme, for which 100 episodes would be
   far too noisy to prune against); keep the removal if the return is at least the original's
   minus ``max_drop``, else try the next candidate (up to ``candidates`` of them), and stop when
   none passes.

With ``max_block`` > 1 a measurement may remove several rules at once, so a policy of hundreds of
rules (HVAC) does not need one return measurement per rule: after a kept removal the next try
removes a block of the next-best rules by step 1's ranking, twice as many as the last (up to
``max_block``); a rejected block is halved, and at one rule the search above goes on. With
``max_block`` = 1 (the default) every step removes one rule, as described.

The written policy is the canonical form of the last kept one, measured once more the way
``nsac eval`` measures it (``runner.policy_return``: same episodes and seed, or the exact
return); if that measurement fell below the bound the previous kept policy is
taken instead, so the result never scores below it. Its rules and explanations are exact for the new policy (they are its own rules).

Every kept removal is chosen on the same episodes, so a long chain of removals drifts onto the
policies that happen to score well there (Acrobot, 100 pruning episodes: 10 parameters above -85
there, -85.8 on 1,000 fresh ones, 3 of 10 seeds above -85). With ``validation_episodes`` the written policy must also lose at
most ``max_drop`` against the original on that many other episodes (seed ``validation_seed``),
which take no part in choosing the removals: the last kept policy within the bound on both is
written (early stopping along the chain of removals).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

import envs
from nsac_jax.core import rules as rules_lib
from nsac_jax.core.refit import newton_refit
from nsac_jax.policies.canonical import SharedRule
from nsac_jax.policies.policy import RulePolicy
from nsac_jax.running.runner import checked_spec, greedy_rollouts, policy_return
from nsac_jax.running.visited import visited_states
from nsac_jax.util.seeds import MAX_SEED, check_seed


@dataclasses.dataclass(frozen=True)
class PruneStep:
    """One kept removal: the rules removed together (one, or a block with ``max_block`` > 1), the
    greedy decisions each changed on the state sample when removed alone before the refit
    (``changed``), the decisions the policy changes after the refit or the plain removal,
    whichever was kept (``changed_after_refit``), and the policy's parameters and greedy return
    afterwards."""

    removed: tuple[SharedRule, ...]
    changed: tuple[int, ...]
    changed_after_refit: int
    parameters: int
    return_mean: float


@dataclasses.dataclass(frozen=True)
class PruneResult:
    """The pruned policy (canonical form) with its measured return, the original's, the bound
    (original return - max_drop), the kept removals in order, how returns were measured
    (``"exact"`` or ``"<N> episodes"``), and the written policy's greedy return on the validation
    episodes, the original's, and the bound there (the original's - max_drop; all None without
    them)."""

    policy: RulePolicy
    return_mean: float
    original_return: float
    bound: float
    steps: tuple[PruneStep, ...]
    evaluation: str
    validation_return: float | None = None
    validation_original: float | None = None
    validation_bound: float | None = None


def _cross_entropy(scores: jax.Array, target: jax.Array) -> jax.Array:
    """``-sum_a p_a log softmax(F)_a`` for scores F [A] and target probabilities p [A]."""
    return -jnp.sum(target * jax.nn.log_softmax(scores))


def shared_ensemble(rules: Sequence[SharedRule], num_actions: int, max_conditions: int) -> rules_lib.RuleEnsemble:
    """Shared rules as padded tensors [A, K, C] with slot k = rule k in every action (its
    conditions repeated), ``rule_mask[a, k]`` where rule k weighs action a."""
    shape = (num_actions, max(len(rules), 1), max(max_conditions, 1))
    arrays = {"features": np.zeros(shape, np.int32), "thresholds": np.zeros(shape, np.float32),
              "signs": np.ones(shape, np.float32), "cond_mask": np.zeros(shape, bool),
              "weights": np.zeros(shape[:2], np.float32), "rule_mask": np.zeros(shape[:2], bool)}
    for k, rule in enumerate(rules):
        arrays["weights"][:, k] = rule.weights
        arrays["rule_mask"][:, k] = np.asarray(rule.weights) != 0
        for c, cond in enumerate(rule.conditions):
            arrays["features"][:, k, c] = cond.feature
            arrays["thresholds"][:, k, c] = cond.threshold
            arrays["signs"][:, k, c] = 1.0 if cond.op == "<=" else -1.0
            arrays["cond_mask"][:, k, c] = True
    return rules_lib.RuleEnsemble(**{name: jnp.asarray(v) for name, v in arrays.items()})


def decisions_changed(outputs: np.ndarray, weights: np.ndarray, keep: np.ndarray, target: np.ndarray) -> np.ndarray:
    """For every rule k, the states whose greedy action differs from ``target`` [N] once rule k
    is removed (no refit). outputs [N, A, K] 0/1, weights [A, K] (0 where unused), keep [K] bool
    -> int [K] (removed rules: a count past N, so they are never chosen)."""
    w = weights * keep[None, :]
    logits = np.einsum("nak,ak->na", outputs, w)
    without = logits[None] - np.einsum("nak,ak->kna", outputs, w)  # [K, N, A]
    changed = (np.argmax(without, axis=-1) != target[None]).sum(axis=-1)
    return np.where(keep, changed, len(target) + 1)


def prune_policy(policy: RulePolicy, env_id: str, max_drop: float = 0.0, episodes: int = 100, num_states: int = 4000,
                 seed: int = 0, candidates: int = 3, reg: float = 1e-3, newton_steps: int = 30,
                 exact: bool | None = None, max_block: int = 1, validation_episodes: int = 0,
                 validation_seed: int | None = None, log: Callable[[str], None] | None = None) -> PruneResult:
    """Prune ``policy`` on ``env_id`` (see the module docstring). Returns are greedy means over
    ``episodes`` episodes from ``seed`` (as ``nsac eval --episodes --seed``), or with ``exact``
    (default: whenever ``env_id`` has an exact return) the exact expected return; decisions and
    the refit use ``num_states`` states the original visits (half sampled, half greedy); up to
    ``max_block`` rules go in one measurement (module docstring); with ``validation_episodes`` the
    written policy also loses at most ``max_drop`` on that many episodes of ``validation_seed``
    (default ``seed + 2``, mod 2^32, so that ``seed + 1`` stays free for a held-out check; module docstring). Raises
    ``ValueError`` naming a bad argument, ``UsageError`` for an env the policy does not fit."""
    if isinstance(max_drop, bool) or not isinstance(max_drop, (int, float)) or not math.isfinite(max_drop) or max_drop < 0:
        raise ValueError(f"max_drop: expected a finite number >= 0, got {max_drop!r}")
    seed = check_seed(seed)
    validation_seed = check_seed((seed + 2) % (MAX_SEED + 1) if validation_seed is None else validation_seed,
                                 "validation_seed")
    for name, value, low in (("episodes", episodes, 1), ("num_states", num_states, 2), ("candidates", candidates, 1),
                             ("newton_steps", newton_steps, 1), ("max_block", max_block, 1),
                             ("validation_episodes", validation_episodes, 0)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"{name}: expected an integer >= {low}, got {value!r}")
    if validation_episodes and validation_seed == seed:
        raise ValueError(f"validation_seed: the validation episodes must not be the pruning episodes; expected a seed "
                         f"other than seed = {seed}")
    log = log or (lambda _: None)
    exact = checked_spec(policy, env_id).has_exact_return if exact is None else exact
    if exact and validation_episodes:
        raise ValueError("validation_episodes: the return is measured exactly here, so there are no episodes to "
                         "overfit and none to validate on; expected 0")

    original_return = policy_return(policy, env_id, episodes, seed, exact)
    evaluation = "exact" if exact else f"{episodes} episodes"
    bound = original_return - max_drop
    validation_original = policy_return(policy, env_id, validation_episodes, validation_seed) if validation_episodes else None
    validation_bound = None if validation_original is None else validation_original - max_drop
    states = np.concatenate([visited_states(policy, env_id, num_states // 2, seed=seed),
                             visited_states(policy, env_id, num_states - num_states // 2, seed=seed, greedy=True)])
    target_probs = policy.probabilities(states).astype(np.float32)  # [N, A]
    target = policy.act(states)  # [N]

    rules = policy.canonical().stored_rules()
    num_actions = len(policy.action_names)
    ensemble = shared_ensemble(rules, num_actions, max([len(r.conditions) for r in rules] + [1]))
    pattern = np.asarray(ensemble.rule_mask)  # [A, K]: which weights may be nonzero
    outputs = rules_lib.rule_outputs(ensemble, jnp.asarray(states))  # [N, A, K], 0 where a rule does not weigh a
    params = np.array([len(r.conditions) + r.num_weights for r in rules])  # [K]
    env, env_params = envs.make(env_id)
    rollouts = None if exact else greedy_rollouts(env_id, episodes, seed, policy.action_mask)

    # the state sample enters as arguments, not as constants XLA would fold at compile time
    fit = jax.jit(lambda weights, rule_mask, outputs, probs: newton_refit(
        weights, rule_mask, outputs, _cross_entropy, probs, jnp.ones(len(states), jnp.float32), reg, newton_steps))

    def refit(weights, rule_mask):
        return fit(weights, rule_mask, outputs, jnp.asarray(target_probs))

    greedy_on = jax.jit(lambda weights, rule_mask, obs: rules_lib.greedy_actions(
        ensemble.replace(weights=weights, rule_mask=rule_mask), obs))

    def greedy_return(weights, rule_mask) -> float:
        if exact:
            return env.exact_return(env_params, lambda obs: greedy_on(weights, rule_mask, obs))
        # the same rollout and float64 mean as policy_return, which measured the bound
        return float(rollouts(ensemble.replace(weights=jnp.asarray(weights), rule_mask=jnp.asarray(rule_mask))).mean())

    def as_policy(weights: np.ndarray, keep: np.ndarray) -> RulePolicy:
        kept = [SharedRule(r.conditions, tuple(float(w) for w in weights[:, k])) for k, r in enumerate(rules) if keep[k]]
        return RulePolicy.from_shared(policy.env, policy.feature_names, policy.action_names, kept,
                                      policy.action_mask).canonical()

    weights, keep = np.asarray(ensemble.weights) * pattern, np.ones(len(rules), bool)
    kept_states, steps = [(weights, keep)], []
    log(f"original: {policy.complexity()['parameters']} parameters, greedy return {original_return:.3f} "
        f"(bound {bound:.3f}), {len(states)} visited states"
        + (f"; {validation_original:.3f} on the validation episodes (bound {validation_bound:.3f})"
           if validation_episodes else ""))

    sample_outputs = np.asarray(outputs)  # [N, A, K]

    def decisions_off(w: np.ndarray) -> int:
        """How many of the sample's greedy decisions the weights ``w`` [A, K] change."""
        return int((np.argmax(np.einsum("nak,ak->na", sample_outputs, w), -1) != target).sum())

    def try_removing(block: list[int], changed: np.ndarray) -> bool:
        """Remove the rules ``block``, with the refit or without it (whichever changes fewer of the
        sample's greedy decisions); keep the result if its return passes the bound (``changed``
        [K]: each rule's decisions changed, for the record)."""
        nonlocal weights, keep
        trial_keep = keep.copy()
        trial_keep[block] = False
        mask = pattern & trial_keep[None, :]
        plain = weights * mask
        refitted = np.asarray(refit(jnp.asarray(plain), jnp.asarray(mask))) * mask
        trial, after = min(((w, decisions_off(w)) for w in (plain, refitted)), key=lambda t: t[1])  # plain on a tie
        score = float(greedy_return(jnp.asarray(trial), jnp.asarray(mask)))
        if score < bound:
            return False
        weights, keep = trial, trial_keep
        kept_states.append((weights, keep))
        steps.append(PruneStep(tuple(rules[k] for k in block), tuple(int(changed[k]) for k in block), after,
                               as_policy(weights, keep).complexity()["parameters"], score))
        log(f"removed rule{'s' if len(block) > 1 else ''} {', '.join(map(str, block))} "
            f"({', '.join(str(int(changed[k])) for k in block)} decisions changed, {after} after refit): "
            f"{steps[-1].parameters} parameters, greedy return {score:.3f}")
        return True

    block = 1  # rules per measurement: doubles after a kept removal, halves after a rejected block
    while keep.sum() > 0:
        changed = decisions_changed(sample_outputs, weights, keep, target)
        ranked = [int(k) for k in np.lexsort((-params, changed)) if keep[k]]
        if block > 1 and len(ranked) > 1:
            block = min(2 * block, max_block) if try_removing(ranked[:block], changed) else block // 2
            continue
        if not any(try_removing([k], changed) for k in ranked[:candidates]):
            break
        block = min(2, max_block)
    for weights, keep in reversed(kept_states):  # re-measure what is written, as `nsac eval` does
        pruned = as_policy(weights, keep)
        held = policy_return(pruned, env_id, validation_episodes, validation_seed) if validation_episodes else None
        if held is None or held >= validation_bound:
            measured = policy_return(pruned, env_id, episodes, seed, exact)
            if measured >= bound:
                return PruneResult(pruned, measured, original_return, bound, tuple(steps), evaluation, held,
                                   validation_original, validation_bound)
        below = "on the validation episodes" if held is not None and held < validation_bound else "measured as nsac eval does"
        steps = steps[:-1]
        log(f"the last kept policy ({pruned.complexity()['parameters']} parameters) is below the bound {below}: "
            "stepping back")
    return PruneResult(policy, original_return, original_return, bound, (), evaluation, validation_original,
                       validation_original, validation_bound)
