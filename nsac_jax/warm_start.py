"""Neural warm start (Appendix E of the NSAC paper): A2C with an MLP actor trains the critic
for ``warm_start_steps`` env steps; the MLP actor is then dropped and the rule actor starts
empty on top of the pretrained critic."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from nsac_jax.critic import MLP
from nsac_jax.rollout import collect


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

        def act(k, obs):
            logits = actor.apply(actor_params, obs)
            return jax.random.categorical(k, logits).astype(jnp.int32), jax.nn.log_softmax(logits)

        runner, traj = collect(rollout_key, trainer.env, trainer.env_params, state.runner, act, c.rollout_steps)
        adv, state, _ = trainer.critic_update(critic_key, state, traj)
        if c.normalize_advantages:
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)

        def actor_loss(params):
            logp = jax.nn.log_softmax(actor.apply(params, traj.obs))
            chosen = jnp.take_along_axis(logp, traj.action[..., None], axis=-1)[..., 0]
            entropy = -jnp.sum(jnp.exp(logp) * logp, axis=-1)
            return -jnp.mean(adv * chosen) - 0.01 * jnp.mean(entropy)

        grads = jax.grad(actor_loss)(actor_params)
        updates, actor_opt_state = actor_opt.update(grads, actor_opt_state, actor_params)
        state = state.replace(runner=runner, key=key)
        return (state, optax.apply_updates(actor_params, updates), actor_opt_state), None

    carry = (state.replace(key=key), actor_params, actor_opt.init(actor_params))
    (state, _, _), _ = jax.lax.scan(a2c_update, carry, None, length=c.warm_start_updates)
    return state
