"""Critic warm starts, run by ``Trainer.init`` before the first boosting step.

* :func:`warm_start`, the neural warm start (Appendix E of the NSAC paper): A2C with an MLP actor
  trains the critic for ``warm_start_steps`` env steps; the MLP actor is then dropped and the
  rule actor starts empty on top of the pretrained critic. The actor step is the A2C baseline's
  (:class:`nsac_jax.learning.networks.A2CStep`), run with NSAC's critic update.
* :func:`critic_warmup`: ``critic_warmup_steps`` env steps of NSAC's own rollouts and critic
  epochs with the rule actor held fixed (its starting rules, e.g. an imitated controller's), so
  that the first policy-gradient step sees advantages of a critic fitted to that actor."""

from __future__ import annotations

import jax
import optax

from nsac_jax.learning.networks import MLP, A2CStep, ActorState, normalize_advantages


def warm_start(trainer, state):
    """Run ``config.warm_start_updates`` A2C updates from ``state``; returns the state with the
    trained critic (and its optimizer state), the advanced envs and key, update counter unchanged."""
    c = trainer.config
    actor = MLP((64, 64), out=trainer.num_actions)
    actor_opt = optax.chain(optax.clip_by_global_norm(0.5), optax.adam(c.warm_start_lr))
    step = A2CStep(trainer.env, trainer.env_params, actor, actor_opt, c.rollout_steps, 0.01)
    key, init_key = jax.random.split(state.key)
    actor_params = actor.init(init_key, state.runner.obs)

    def a2c_update(carry, _):
        state, actor_state = carry
        key, rollout_key, critic_key = jax.random.split(state.key, 3)

        def critic_step(k, traj):
            adv, new_state, _ = trainer.critic_update(k, state, traj)
            return (normalize_advantages(adv) if c.normalize_advantages else adv), new_state

        out = step(rollout_key, critic_key, state.runner, actor_state, critic_step)
        return (out.critic_aux.replace(runner=out.runner, key=key), out.actor), None

    carry = (state.replace(key=key), ActorState(actor_params, actor_opt.init(actor_params)))
    (state, _), _ = jax.lax.scan(a2c_update, carry, None, length=c.warm_start_updates)
    return state


def critic_warmup(trainer, state):
    """Run ``config.critic_warmup_updates`` updates of rollout and critic epochs only (the rule
    actor ``state.ensemble`` unchanged, the count bonus counted as in training); returns the state
    with the fitted critic, the advanced envs and key, update counter unchanged."""

    def critic_only(state, _):
        key, rollout_key, critic_key = jax.random.split(state.key, 3)
        runner, traj, _, state = trainer.rollout(rollout_key, state)
        _, state, _ = trainer.critic_update(critic_key, state, traj)
        return state.replace(runner=runner, key=key), None

    state, _ = jax.lax.scan(critic_only, state, None, length=trainer.config.critic_warmup_updates)
    return state
