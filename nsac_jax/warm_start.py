"""Neural warm start (Appendix E of the NSAC paper): A2C with an MLP actor trains the critic
for ``warm_start_steps`` env steps; the MLP actor is then dropped and the rule actor starts
empty on top of the pretrained critic. The A2C update is the baseline's
(:func:`nsac_jax.baselines.a2c.a2c_step`), run with NSAC's critic update."""

from __future__ import annotations

import jax
import optax

from nsac_jax.baselines.a2c import a2c_step
from nsac_jax.critic import MLP


def warm_start(trainer, state):
    """Run ``config.warm_start_updates`` A2C updates from ``state``; returns the state with the
    trained critic (and its optimizer state), the advanced envs and key, update counter unchanged."""
    c = trainer.config
    actor = MLP((64, 64), out=trainer.num_actions)
    actor_opt = optax.chain(optax.clip_by_global_norm(0.5), optax.adam(c.warm_start_lr))
    key, init_key = jax.random.split(state.key)
    actor_params = actor.init(init_key, state.runner.obs)

    def a2c_update(carry, _):
        state, actor_params, actor_opt_state = carry
        key, rollout_key, critic_key = jax.random.split(state.key, 3)

        def critic_step(k, traj):
            adv, new_state, _ = trainer.critic_update(k, state, traj)
            if c.normalize_advantages:
                adv = (adv - adv.mean()) / (adv.std() + 1e-8)
            return adv, new_state

        runner, actor_params, actor_opt_state, _, state = a2c_step(
            rollout_key, critic_key, trainer.env, trainer.env_params, state.runner, actor, actor_opt,
            actor_params, actor_opt_state, c.rollout_steps, critic_step, 0.01,
        )
        return (state.replace(runner=runner, key=key), actor_params, actor_opt_state), None

    carry = (state.replace(key=key), actor_params, actor_opt.init(actor_params))
    (state, _, _), _ = jax.lax.scan(a2c_update, carry, None, length=c.warm_start_updates)
    return state
