"""A NaN produced inside training is reported with the update and seed where it first appeared."""

import jax.numpy as jnp
import pytest
from gymnax.environments.classic_control.cartpole import CartPole

import envs
from nsac_jax.learning.config import NSACConfig
from nsac_jax.running.runner import TrainingStopped, run_training


class NaNAfterCartPole(CartPole):
    """CartPole whose reward turns NaN once the env's step counter passes 40."""

    def step_env(self, key, state, action, params):
        obs, state, reward, done, info = super().step_env(key, state, action, params)
        return obs, state, jnp.where(state.time > 40, jnp.nan, reward), done, info


@pytest.mark.slow
def test_nan_reward_is_reported_with_update_and_seed():
    envs.register("NaNCartPole-v0", lambda: (NaNAfterCartPole(), NaNAfterCartPole().default_params),
                  envs.spec("CartPole-v1").feature_names, envs.spec("CartPole-v1").action_names)
    config = NSACConfig(env="NaNCartPole-v0", num_envs=2, rollout_steps=16, total_steps=2 * 16 * 8,
                        num_rules=2, max_conditions=2, critic_epochs=1, critic_minibatches=2)
    with pytest.raises(TrainingStopped, match=r"non-finite value .* at update \d+, seed \d") as info:
        run_training(config, 2, 0, log=lambda m: None)
    assert info.value.exit_code == 1
