"""benchmarks/postman_rules.py: the hand-written rule policies move as their controllers decide."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from postman_cases import reference_choice

from envs import postman

ENV = postman.Postman()
MOVE = {postman.SOUTH: (0, 1), postman.NORTH: (0, -1), postman.EAST: (1, 1), postman.WEST: (1, -1)}


def _visited_states(params, num=128, steps=24):
    """Observations [N, d] and masks [N, 6] of random walks from random resets (unfinished ones)."""
    @jax.jit
    def walk(key):
        _, state = jax.vmap(ENV.reset_env, in_axes=(0, None))(jax.random.split(key, num), params)

        def body(state, step_key):
            seen = jax.vmap(ENV.get_obs)(state), jax.vmap(ENV.action_mask, in_axes=(0, None))(state, params)
            action = jax.random.randint(step_key, (num,), 0, 6)
            state = jax.vmap(ENV.step_env, in_axes=(None, 0, 0, None))(step_key, state, action, params)[1]
            return state, seen

        return jax.lax.scan(body, state, jax.random.split(key, steps))[1]

    obs, masks = (np.asarray(a).reshape(num * steps, -1) for a in walk(jax.random.key(11)))
    unfinished = ~np.all(obs[:, 2::5] == postman.DELIVERED, axis=1)
    return obs[unfinished], masks[unfinished]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["letter-order", "letter-order-detour"])
def test_hand_written_rules_hand_where_the_controller_does_and_move_toward_its_letter(name):
    from benchmarks import postman_rules

    params = postman.EnvParams()
    obs, masks = _visited_states(params)
    policy = postman_rules.controller_rules("Postman-v0", name)
    assert policy.action_mask
    ours = policy.act(obs, masks)
    theirs = np.asarray(postman.CONTROLLERS[name](jnp.asarray(obs), params.num_letters))
    single_axis = 0
    for o, a, c in zip(obs.tolist(), ours, theirs):
        _, offset = reference_choice(o, name)
        if offset is None:   # a letter is handed here: dropoff before pickup, as the controller
            assert a == c
            continue
        assert a in MOVE
        axis, sign = MOVE[a]
        assert offset[axis] * sign > 0   # one step shorter to the controller's letter's next cell
        if 0 in offset:   # only one move shortens it: the controller's
            single_axis += 1
            assert a == c
    assert single_axis > 100 and set(theirs.tolist()) == set(range(6))
