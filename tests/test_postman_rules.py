"""benchmarks/postman_rules.py: the hand-written rule policies move as their controllers decide."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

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


def _chosen_letter(o, rings):
    """The letter the controller heads for (pure Python): the first open letter within ring 1,
    ..., ring ``rings`` (Chebyshev), else the first open one. -> (index, offset) or None when a
    letter is handed here."""
    offsets = []
    for i in range(postman.num_letters_of(len(o))):
        status = o[2 + 5 * i]
        offset = (o[3 + 5 * i], o[4 + 5 * i]) if status == 0 else (o[5 + 5 * i], o[6 + 5 * i])
        if status != 2 and offset == (0, 0):
            return None
        offsets.append(offset if status != 2 else None)
    open_ = [i for i, off in enumerate(offsets) if off is not None]
    for ring in range(1, rings + 1):
        near = [i for i in open_ if max(abs(offsets[i][0]), abs(offsets[i][1])) <= ring]
        if near:
            return near[0], offsets[near[0]]
    return open_[0], offsets[open_[0]]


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
        chosen = _chosen_letter(o, postman_rules.HAND_WRITTEN[name])
        if chosen is None:   # a letter is handed here: dropoff before pickup, as the controller
            assert a == c
            continue
        _, offset = chosen
        assert a in MOVE
        axis, sign = MOVE[a]
        assert offset[axis] * sign > 0   # one step shorter to the controller's letter's next cell
        if 0 in offset:   # only one move shortens it: the controller's
            single_axis += 1
            assert a == c
    assert single_axis > 100 and set(theirs.tolist()) == set(range(6))
