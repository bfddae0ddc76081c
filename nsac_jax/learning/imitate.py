"""Imitation: fit a rule policy to an existing controller's actions on the states it visits.

``imitate(env_id, controller)`` runs the controller (``controller(obs [N, d], legal [N, A] bool)
-> actions [N]``, jittable; ``legal`` is all true unless the env runs masked) in ``num_envs`` envs
for ``steps`` steps each, then fits one rule ensemble per action by supervised OGB with the
softmax cross-entropy ``-log softmax(f(s))[a_controller(s)]`` (over the legal actions only with
``action_mask``): the NSAC actor's boosting step (``core.boosting.boost_step``), grown
``num_rules`` times, the weights refit by Newton steps with the L2 penalty ``reg`` after every
rule. The result is a ``RulePolicy`` that ``nsac train --init-policy`` can start from. ``controller_from_spec`` reads the CLI's
``rbc | letter-order | letter-order-detour | nearest-letter | constant:K | FILE``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from nsac_jax.core import boosting, ogb, propositions
from nsac_jax.core.rules import RuleEnsemble, empty_ensemble, greedy_actions, masked_logits
from nsac_jax.learning.rollout import collect, reset_runner
from nsac_jax.policies.policy import PolicyFormatError, RulePolicy, same_names
from nsac_jax.util.seeds import seed_key

Controller = Callable[[jax.Array, jax.Array], jax.Array]


def cross_entropy(score: jax.Array, action: jax.Array) -> jax.Array:
    """Per-sample softmax cross-entropy of the scores ``[A]`` against the controller's action."""
    return -jax.nn.log_softmax(score)[action]


def masked_cross_entropy(score: jax.Array, target: tuple[jax.Array, jax.Array]) -> jax.Array:
    """As :func:`cross_entropy` over the legal actions only: ``target = (action (), mask [A])``,
    the softmax with illegal scores at ``-inf`` (a legal ``action`` keeps it finite, and an
    illegal score gets no gradient)."""
    action, mask = target
    return -jax.nn.log_softmax(masked_logits(score, mask))[action]


def controller_from_spec(text: str, env_id: str) -> tuple[Controller, bool]:
    """``"rbc"`` (``envs.hvac.rule_based_controller``, envs with a ``month`` feature), a name of
    ``envs.postman.CONTROLLERS`` (the Postman envs), ``"constant:K"`` (action index or name K) or a
    rule-policy file's greedy policy (for ``env_id`` or an env with the same feature and action
    names; a file trained with masks acts over the legal actions). -> (controller, whether it needs
    the env's action masks). ``ValueError`` names the problem."""
    import envs
    from envs import hvac, postman

    spec = envs.spec(env_id)
    if text == "rbc":
        if "month" not in spec.feature_names:
            raise ValueError(f"--controller: rbc needs a 'month' feature; {env_id} has none")
        return (lambda obs, legal: hvac.rule_based_controller(obs, spec.feature_names)), False
    if text in postman.CONTROLLERS:
        num_letters = postman.num_letters_of(spec.obs_dim)
        if spec.feature_names != postman.feature_names(num_letters):
            raise ValueError(f"--controller: {text} is a Postman controller; {env_id} is not a Postman env")
        return (lambda obs, legal: postman.CONTROLLERS[text](obs, num_letters)), False
    if text.startswith("constant:"):
        name = text.split(":", 1)[1]
        if name in spec.action_names:
            action = spec.action_names.index(name)
        elif name.isdigit() and int(name) < spec.num_actions:
            action = int(name)
        else:
            raise ValueError(f"--controller: constant:{name} is neither an action index in [0, {spec.num_actions - 1}] "
                             f"nor an action name of {env_id}")
        return (lambda obs, legal: jnp.full(obs.shape[:-1], action, jnp.int32)), False
    try:
        policy = RulePolicy.load(text)
    except PolicyFormatError as e:
        raise ValueError(f"--controller: expected rbc, {', '.join(postman.CONTROLLERS)}, constant:K or a policy "
                         f"file; {e}") from None
    if not same_names(policy, spec):
        raise ValueError(f"--controller: the policy is for {policy.env!r}, not for {env_id!r} "
                         "(different observation or action names)")
    ensemble = policy.ensemble
    return (lambda obs, legal: greedy_actions(ensemble, obs, legal if policy.action_mask else None)), policy.action_mask


@dataclasses.dataclass
class Imitation:
    """An imitation's ``policy``, the visited states ``x [n, d]`` and the controller's ``actions [n]``
    it was fitted on, and the fraction of them where the policy's greedy action agrees."""

    policy: RulePolicy
    x: np.ndarray
    actions: np.ndarray
    agreement: float


def visited(env_id: str, controller: Controller, num_envs: int, steps: int, key: jax.Array,
            masked: bool = False):
    """States the controller visits, its actions there and their legal actions, from ``num_envs``
    envs x ``steps`` steps (auto-reset; n = num_envs * steps). -> (x [n, d] float32, actions [n]
    int32, legal [n, A] bool: the env's action masks where ``masked``, else all true)."""
    import envs

    env, params = envs.make(env_id)

    @jax.jit
    def run(key):
        reset_key, key = jax.random.split(key)
        runner = reset_runner(reset_key, env, params, num_envs, masked)

        def act(_key, obs, mask):
            return controller(obs, mask).astype(jnp.int32), jnp.zeros(mask.shape, jnp.float32)

        _, traj = collect(key, env, params, runner, act, steps)
        n = num_envs * steps
        return traj.obs.reshape(n, -1), traj.action.reshape(-1), traj.mask.reshape(n, -1)

    x, actions, legal = run(key)
    return np.asarray(x), np.asarray(actions), np.asarray(legal)


def fit_imitation(x, actions, num_actions: int, num_rules: int = 12, max_conditions: int = 3,
                  num_thresholds: int = 32, reg: float = 1e-3, newton_steps: int = 10,
                  allowed: np.ndarray | None = None, search: str = "beam", legal=None) -> RuleEnsemble:
    """Rule ensemble ``[num_actions, num_rules, max_conditions]`` fitted by OGB to
    ``actions [n]`` on ``x [n, d]`` (softmax cross-entropy, one rule per action per step);
    ``allowed [d] bool``: the features rules may test (default all); ``search``: "greedy" or
    "beam" (width 4; it finds an interval such as ``6 <= month <= 9`` whose first bound alone
    scores below a correlated feature's, which greedy misses); ``legal [n, A] bool``: fit the
    masked policy (:func:`masked_cross_entropy`), so no rule is spent on what the mask decides."""
    cfg = boosting.SearchConfig(search=search, eps=1e-4, reg=reg, newton_steps=newton_steps, replacement=False, grow_only=True)
    allowed = np.ones(np.shape(x)[1], bool) if allowed is None else np.asarray(allowed, bool)
    loss = cross_entropy if legal is None else masked_cross_entropy

    @jax.jit
    def fit(x, targets):
        weight = jnp.full(x.shape[0], 1.0 / x.shape[0], jnp.float32)
        props = propositions.restrict(propositions.quantile_thresholds(x, num_thresholds), allowed)
        batch = boosting.Batch(x, targets, weight, props, ogb.candidate_extents(x, props))  # once for every search
        ensemble = empty_ensemble(num_actions, num_rules, max_conditions)
        return boosting.boost_steps(ensemble, batch, loss, cfg, num_rules)[0]

    actions = jnp.asarray(actions, jnp.int32)
    return fit(jnp.asarray(x, jnp.float32), actions if legal is None else (actions, jnp.asarray(legal, bool)))


def imitate(env_id: str, controller: Controller | str, num_rules: int = 12, max_conditions: int = 3,
            num_envs: int = 1, steps: int | None = None, seed: int = 0, num_thresholds: int = 32,
            reg: float = 1e-3, newton_steps: int = 10, exclude: tuple[str, ...] = (),
            max_states: int = 8192, search: str = "beam", action_mask: bool = False) -> Imitation:
    """Fit a rule policy for ``env_id`` to ``controller`` (a function or a
    :func:`controller_from_spec` string) on the states it visits in ``num_envs`` envs x ``steps``
    steps (default: one episode, the env's step limit); at most ``max_states`` of them, evenly
    spaced, enter the fit, and ``agreement`` is measured on all. ``exclude``: feature names the
    rules may not test (e.g. an HVAC env's setpoints, which repeat the controller's previous
    action and would let the rules copy it instead of its reason). ``action_mask``: the policy
    runs with the env's action masks (its file says so, as ``nsac train --action-mask``'s): fitted
    and measured over the legal actions only; ``ValueError`` on an env without masks, and where the
    controller takes an illegal action (whose masked loss would be infinite, so no step could lower
    it). A controller that is a masked policy file runs with the env's masks either way.
    -> :class:`Imitation`."""
    import envs
    from nsac_jax.learning.evaluate import episode_limit

    spec = envs.spec(env_id)
    unknown = [name for name in exclude if name not in spec.feature_names]
    if unknown:
        raise ValueError(f"exclude: {unknown} are not features of {env_id}")
    if action_mask and not spec.has_action_mask:
        raise ValueError(f"--action-mask: {env_id} has no action masks")
    controller, needs_mask = controller_from_spec(controller, env_id) if isinstance(controller, str) else (controller, False)
    steps = episode_limit(envs.make(env_id)[1]) if steps is None else steps
    x, actions, legal = visited(env_id, controller, num_envs, steps, seed_key(seed), action_mask or needs_mask)
    illegal = ~legal[np.arange(len(actions)), actions]
    if action_mask and illegal.any():
        raise ValueError(f"--action-mask: the controller takes an illegal action on {int(illegal.sum())} of "
                         f"{len(actions)} visited states; a masked policy cannot imitate it")
    fit = np.unique(np.linspace(0, len(x) - 1, min(max_states, len(x))).round().astype(int))
    allowed = np.array([name not in exclude for name in spec.feature_names])
    ensemble = fit_imitation(x[fit], actions[fit], spec.num_actions, num_rules, max_conditions, num_thresholds, reg,
                             newton_steps, allowed, search, legal[fit] if action_mask else None)
    greedy = greedy_actions(ensemble, jnp.asarray(x), jnp.asarray(legal) if action_mask else None)
    agreement = float(np.mean(np.asarray(greedy) == actions))
    return Imitation(RulePolicy.from_ensemble(ensemble, spec, action_mask), x, actions, agreement)
