"""Postman-v0: hand-written episodes, the spec's corner cases, and the exact optimal return."""

import heapq

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from postman_cases import reference_choice

import envs
from envs import postman

SOUTH, NORTH, EAST, WEST, PICKUP, DROPOFF = range(6)
ENV = postman.Postman()
step_env = jax.jit(ENV.step_env)
step = jax.jit(ENV.step)


def _state(pos, pickup, dest, status=None, time=0):
    """A hand-made state: ``pos`` (row, col), ``pickup``/``dest`` lists of (row, col)."""
    return postman.EnvState(
        pos=jnp.array(pos, jnp.int32),
        pickup=jnp.array(pickup, jnp.int32),
        dest=jnp.array(dest, jnp.int32),
        status=jnp.array(status if status is not None else [0] * len(pickup), jnp.int32),
        time=jnp.int32(time),
    )


def _reset_batch(key, num, params):
    """``num`` fresh episodes: batched ``(obs, state)``."""
    return jax.vmap(ENV.reset, in_axes=(0, None))(jax.random.split(key, num), params)


def _run(state, actions, params):
    """Step ``actions`` without auto-reset; returns the rewards, terminations and states."""
    rewards, ends, states = [], [], []
    for action in actions:
        _, state, reward, terminated, _ = step_env(jax.random.key(0), state, action, params)
        rewards.append(float(reward))
        ends.append(bool(terminated))
        states.append(state)
    return rewards, ends, states


def test_registration_and_spaces():
    env, params = envs.make("Postman-v0")
    assert isinstance(env, postman.Postman)
    assert (params.grid_size, params.num_letters, params.max_steps) == (5, 3, 200)
    assert params.max_steps_in_episode == 200
    spec = envs.spec("Postman-v0")
    assert spec.action_names == ("south", "north", "east", "west", "pickup", "dropoff")
    assert spec.obs_dim == 17 and spec.feature_names[:7] == (
        "row", "col", "letter0_status", "letter0_pickup_drow", "letter0_pickup_dcol",
        "letter0_dest_drow", "letter0_dest_dcol",
    )
    assert spec.feature_names[-1] == "letter2_dest_dcol"
    assert env.observation_space(params).shape == (17,)
    assert env.action_space(params).n == 6


def test_observation_layout():
    state = _state((1, 2), [(0, 4), (3, 3)], [(4, 0), (1, 2)], status=[0, 1])
    obs = ENV.get_obs(state)
    assert obs.dtype == jnp.float32
    np.testing.assert_array_equal(obs, [1, 2, 0, -1, 2, 3, -2, 1, 2, 1, 0, 0])


def test_hand_written_episode_two_letters_delivered_together():
    params = postman.EnvParams(num_letters=2)
    state = _state((0, 0), [(0, 0), (1, 2)], [(0, 2), (0, 2)])
    actions = [PICKUP, EAST, EAST, SOUTH, PICKUP, NORTH, DROPOFF]
    rewards, ends, states = _run(state, actions, params)
    assert rewards == [-1, -1, -1, -1, -1, -1, 40]
    assert ends == [False] * 6 + [True]
    assert [s.status.tolist() for s in states] == [
        [1, 0], [1, 0], [1, 0], [1, 0], [1, 1], [1, 1], [2, 2]
    ]
    assert [s.pos.tolist() for s in states][:4] == [[0, 0], [0, 1], [0, 2], [1, 2]]
    assert int(states[-1].time) == 7


def test_hand_written_episode_with_mistakes():
    params = postman.EnvParams(grid_size=3, num_letters=1)
    state = _state((2, 2), [(1, 1)], [(0, 1)])
    actions = [DROPOFF, PICKUP, NORTH, WEST, PICKUP, PICKUP, DROPOFF, NORTH, DROPOFF]
    rewards, ends, _ = _run(state, actions, params)
    # nothing carried, nothing here, move, move, picked, already carried, wrong cell, move, done
    assert rewards == [-10, -10, -1, -1, -1, -10, -10, -1, 20]
    assert ends == [False] * 8 + [True]


def test_moves_are_clamped_at_the_edges():
    params = postman.EnvParams()
    corner = _state((0, 0), [(2, 2)] * 3, [(3, 3)] * 3)
    for action in (NORTH, WEST):
        _, state, reward, _, _ = step_env(jax.random.key(0), corner, action, params)
        assert state.pos.tolist() == [0, 0] and float(reward) == -1
    far = corner.replace(pos=jnp.array([4, 4]))
    for action in (SOUTH, EAST):
        _, state, reward, _, _ = step_env(jax.random.key(0), far, action, params)
        assert state.pos.tolist() == [4, 4] and float(reward) == -1
    moved = [step_env(jax.random.key(0), far, a, params)[1].pos.tolist() for a in (NORTH, WEST)]
    assert moved == [[3, 4], [4, 3]]


def test_two_letters_at_one_cell_are_picked_up_together_and_delivered_apart():
    params = postman.EnvParams(num_letters=3)
    state = _state((2, 2), [(2, 2), (2, 2), (0, 0)], [(2, 3), (2, 4), (1, 1)])
    rewards, _, states = _run(state, [PICKUP, PICKUP, EAST, DROPOFF, EAST, DROPOFF], params)
    assert rewards == [-1, -10, -1, 20, -1, 20]
    assert states[0].status.tolist() == [1, 1, 0]
    assert states[-1].status.tolist() == [2, 2, 0]


def test_dropoff_at_destination_of_a_waiting_letter_fails():
    params = postman.EnvParams(num_letters=1)
    state = _state((1, 1), [(0, 0)], [(1, 1)])
    rewards, ends, states = _run(state, [DROPOFF], params)
    assert rewards == [-10] and ends == [False] and states[0].status.tolist() == [0]


def test_truncation_and_auto_reset():
    params = postman.EnvParams(num_letters=1, max_steps=3)
    state = _state((0, 0), [(4, 4)], [(0, 1)])
    for t in range(3):
        key = jax.random.key(t)
        obs, state, reward, terminated, truncated, info = step(key, state, SOUTH, params)
        assert not bool(terminated) and bool(truncated) == (t == 2)
    assert int(state.time) == 0 and state.status.tolist() == [0]
    np.testing.assert_array_equal(info["final_observation"], [3, 0, 0, 1, 4, -3, 1])
    np.testing.assert_array_equal(obs, ENV.get_obs(state))


def test_termination_on_the_last_allowed_step_is_both():
    params = postman.EnvParams(num_letters=1, max_steps=2)
    state = _state((0, 0), [(0, 0)], [(0, 1)], status=[1])
    _, _, reward, terminated, truncated, _ = step(jax.random.key(0), state, EAST, params)
    assert not bool(terminated) and not bool(truncated)
    state = state.replace(pos=jnp.array([0, 1]), time=jnp.int32(1))
    _, _, reward, terminated, truncated, _ = step(jax.random.key(0), state, DROPOFF, params)
    assert float(reward) == 20 and bool(terminated) and bool(truncated)


def test_reset_distribution():
    params = postman.EnvParams()
    num = 50_000
    obs, state = _reset_batch(jax.random.key(0), num, params)

    def cells(rc):
        return np.asarray(rc[..., 0] * 5 + rc[..., 1]).ravel()

    pickup, dest, pos = cells(state.pickup), cells(state.dest), cells(state.pos)
    assert np.all(pickup != dest) and np.all(np.asarray(state.status) == 0)
    assert bool(jnp.all(ENV.observation_space(params).contains(obs)))
    for cell, draws in ((pos, num), (dest, 3 * num)):
        counts, expected = np.bincount(cell, minlength=25), draws / 25
        assert np.all(np.abs(counts - expected) < 5 * np.sqrt(expected))
    pairs = np.bincount(pickup * 25 + dest, minlength=625).reshape(25, 25)
    expected = 3 * num / 600
    off_diagonal = pairs[~np.eye(25, dtype=bool)]
    assert np.all(np.abs(off_diagonal - expected) < 5 * np.sqrt(expected))


def test_jit_vmap_thousands_of_envs():
    env, params = envs.make("Postman-v0")
    num_envs = 4096

    @jax.jit
    def run(key):
        key_reset, key_run = jax.random.split(key)
        _, state = _reset_batch(key_reset, num_envs, params)

        def body(state, key):
            key_act, key_step = jax.random.split(key)
            action = jax.random.randint(key_act, (num_envs,), 0, 6)
            obs, state, reward, terminated, truncated, _ = jax.vmap(
                env.step, in_axes=(0, 0, 0, None)
            )(jax.random.split(key_step, num_envs), state, action, params)
            return state, (obs, reward, truncated)

        return jax.lax.scan(body, state, jax.random.split(key_run, 250))[1]

    obs, reward, truncated = run(jax.random.key(0))
    assert obs.shape == (250, num_envs, 17)
    assert bool(jnp.all(env.observation_space(params).contains(obs)))
    assert set(np.unique(np.asarray(reward)).tolist()) <= {-10.0, -1.0, 20.0, 40.0, 60.0}
    assert int(jnp.sum(truncated[199])) > 0 and not bool(jnp.any(truncated[:199]))


def _shortest_plan_return(pos, pickup, dest, grid):
    """Independent check: Dijkstra over (cell, statuses); cost = moves + pickups."""
    letters = len(pickup)
    start = (tuple(pos), (0,) * letters)
    best = {start: 0}
    queue = [(0, start)]
    while queue:
        cost, (cell, status) = heapq.heappop(queue)
        if cost > best[(cell, status)]:
            continue
        if all(s == 2 for s in status):
            return 20 * letters - cost
        r, c = cell
        options = [(((min(r + 1, grid - 1), c), status), 1), (((max(r - 1, 0), c), status), 1),
                   (((r, min(c + 1, grid - 1)), status), 1), (((r, max(c - 1, 0)), status), 1)]
        picked = tuple(1 if s == 0 and tuple(p) == cell else s for s, p in zip(status, pickup))
        if picked != status:
            options.append(((cell, picked), 1))
        dropped = tuple(2 if s == 1 and tuple(d) == cell else s for s, d in zip(status, dest))
        if dropped != status:
            options.append(((cell, dropped), 0))
        for nxt, edge in options:
            if cost + edge < best.get(nxt, np.inf):
                best[nxt] = cost + edge
                heapq.heappush(queue, (cost + edge, nxt))
    raise AssertionError("unreachable")


def _values(states, params):
    batch = jax.tree.map(lambda *x: jnp.stack(x), *states)
    return np.asarray(postman.optimal_values(params, batch)).tolist()


def test_optimal_values_by_hand():
    params = postman.EnvParams(num_letters=1)
    states = [
        _state((0, 0), [(0, 0)], [(0, 1)]),  # pickup, east, dropoff: -1 - 1 + 20
        _state((0, 0), [(2, 2)], [(4, 4)]),  # 4 moves, pickup, 4 moves, dropoff
        _state((4, 4), [(4, 4)], [(0, 0)], status=[1]),  # carried already: 8 moves, dropoff
        _state((1, 1), [(0, 0)], [(2, 2)], status=[2]),  # finished: nothing left to earn
    ]
    assert _values(states, params) == [18, 11, 12, 0]
    two = postman.EnvParams(num_letters=2)
    assert _values([_state((0, 0), [(1, 1)] * 2, [(1, 2)] * 2)], two) == [40 - 4]


def test_optimal_values_respect_the_time_limit():
    far = _state((0, 0), [(4, 4)], [(4, 3)])
    # 5 steps: every step costs at least 1 and nothing can be picked up.
    assert _values([far], postman.EnvParams(num_letters=1, max_steps=5)) == [-5]
    # 10 steps: 8 moves and the pickup, one step short of the dropoff.
    assert _values([far], postman.EnvParams(num_letters=1, max_steps=10)) == [-10]
    assert _values([far], postman.EnvParams(num_letters=1, max_steps=11)) == [20 - 10]
    # Time already spent counts against the limit.
    assert _values([far.replace(time=jnp.int32(190))], postman.EnvParams(num_letters=1)) == [-10]


def test_optimal_values_match_an_independent_search():
    params = postman.EnvParams(grid_size=4, num_letters=3)
    _, states = _reset_batch(jax.random.key(5), 12, params)
    values = postman.optimal_values(params, states)
    for i in range(12):
        expected = _shortest_plan_return(
            np.asarray(states.pos[i]).tolist(), np.asarray(states.pickup[i]).tolist(),
            np.asarray(states.dest[i]).tolist(), params.grid_size,
        )
        assert float(values[i]) == expected


def test_optimal_return_of_defaults():
    params = envs.make("Postman-v0")[1]
    value = postman.optimal_return(params, jax.random.key(0), num_layouts=200)
    # Three letters bring 60; a plan needs a pickup and a few moves per letter.
    assert 35 < value < 55
    assert value == postman.optimal_return(params, jax.random.key(0), num_layouts=200)


# ---------------------------------------------------------------------------------------------
# Action masks and the fixed-layout variant.


def _reference_mask(pos, pickup, dest, status, grid):
    """Pure-Python legal actions: on-grid moves, pickup/dropoff where they would do something."""
    r, c = pos
    moves = [r + 1 < grid, r - 1 >= 0, c + 1 < grid, c - 1 >= 0]
    pick = any(s == 0 and tuple(p) == (r, c) for s, p in zip(status, pickup))
    drop = any(s == 1 and tuple(d) == (r, c) for s, d in zip(status, dest))
    return moves + [pick, drop]


def _random_states(key, num, params, steps=30):
    """``num`` states reached by ``steps`` uniform actions from random resets (no auto-reset)."""
    _, state = _reset_batch(key, num, params)
    step_all = jax.jit(jax.vmap(ENV.step_env, in_axes=(None, 0, 0, None)))
    states = []
    for t in range(steps):
        action = jax.random.randint(jax.random.key(100 + t), (num,), 0, 6)
        state = step_all(jax.random.key(0), state, action, params)[1]
        states.append(state)
    return jax.tree.map(lambda *x: jnp.concatenate(x), *states)


def test_action_mask_matches_a_pure_python_reference():
    params = postman.EnvParams(grid_size=3, num_letters=2)
    states = _random_states(jax.random.key(3), 64, params)
    masks = np.asarray(jax.vmap(ENV.action_mask, in_axes=(0, None))(states, params))
    s = jax.tree.map(np.asarray, states)
    for i in range(masks.shape[0]):
        expected = _reference_mask(s.pos[i].tolist(), s.pickup[i].tolist(), s.dest[i].tolist(),
                                   s.status[i].tolist(), params.grid_size)
        assert masks[i].tolist() == expected
    assert masks[:, PICKUP].any() and masks[:, DROPOFF].any() and not masks[:, PICKUP].all()
    # An illegal pickup or dropoff is exactly a -10 attempt; an illegal move is a clamped one.
    rewards = np.asarray(jax.vmap(postman.apply_action, in_axes=(0, None, None))(states, PICKUP, params)[1])
    np.testing.assert_array_equal(rewards == -10, ~masks[:, PICKUP])


def test_step_info_carries_the_mask_of_the_returned_state_across_auto_reset():
    params = postman.EnvParams(num_letters=1, max_steps=3)
    assert envs.spec("Postman-v0").has_action_mask and envs.spec("Postman-Fixed-v0").has_action_mask
    assert not envs.spec("CartPole-v1").has_action_mask
    state = _state((0, 0), [(0, 1)], [(4, 4)], time=2)
    obs, new_state, _, _, truncated, info = step(jax.random.key(1), state, EAST, params)
    assert bool(truncated) and int(new_state.time) == 0
    assert info["action_mask"].tolist() == _reference_mask(
        new_state.pos.tolist(), new_state.pickup.tolist(), new_state.dest.tolist(), [0], 5)
    # The finished episode's last state: at the letter's pickup cell, in the top row.
    assert info["final_action_mask"].tolist() == [True, False, True, True, True, False]


def test_fixed_layout_variant():
    env, params = envs.make("Postman-Fixed-v0")
    assert params.layout == postman.FIXED_LAYOUT and envs.family("Postman-Fixed-v0") == "Postman-v0"
    _, states = _reset_batch(jax.random.key(0), 2000, params)
    fixed = np.asarray(postman.FIXED_LAYOUT)
    assert np.all(np.asarray(states.pickup) == fixed[:, :2]) and np.all(np.asarray(states.dest) == fixed[:, 2:])
    cells = np.asarray(states.pos[:, 0] * 5 + states.pos[:, 1])
    assert set(cells.tolist()) == set(range(25))


def test_fixed_layout_optimum_matches_an_independent_search():
    layouts = [postman.FIXED_LAYOUT, ((1, 1, 3, 2), (3, 0, 0, 3), (2, 4, 4, 4)), ((0, 1, 0, 2),)]
    for layout in layouts:
        params = postman.EnvParams(grid_size=5, num_letters=len(layout), layout=layout)
        expected = np.mean([
            _shortest_plan_return((r, c), [l[:2] for l in layout], [l[2:] for l in layout], 5)
            for r in range(5) for c in range(5)
        ])
        assert abs(postman.optimal_return(params, jax.random.key(0)) - expected) < 1e-4


def test_controllers_match_a_pure_python_reference_on_random_states():
    params = postman.EnvParams()
    states = _random_states(jax.random.key(5), 256, params)
    unfinished = ~np.all(np.asarray(states.status) == postman.DELIVERED, axis=1)
    obs = np.asarray(jax.vmap(ENV.get_obs)(states))[unfinished]
    for name in postman.CONTROLLERS:
        actions = np.asarray(postman.CONTROLLERS[name](jnp.asarray(obs), params.num_letters))
        expected = [reference_choice(o.tolist(), name)[0] for o in obs]
        assert actions.tolist() == expected, name
        assert set(expected) == set(range(6))   # the states exercise every branch


@pytest.mark.slow
def test_controllers_deliver_every_letter_with_legal_actions_only_and_never_cycle():
    """On 200 random layouts and on every start cell of the fixed one, each controller's episode
    delivers every letter, takes no illegal action and never revisits a (cell, statuses) state;
    each return is at most the exact optimum."""
    fixed = postman.EnvParams(layout=postman.FIXED_LAYOUT)
    cases = ((postman.EnvParams(), _reset_batch(jax.random.key(8), 200, postman.EnvParams())[1]),
             (fixed, postman.fixed_start_states(fixed)))
    for params, states in cases:
        optimal = np.asarray(postman.optimal_values(params, states))
        for name, controller in postman.CONTROLLERS.items():
            @jax.jit
            def episode(state):
                def body(carry, _):
                    state, done, ret = carry
                    action = controller(ENV.get_obs(state), params.num_letters)
                    legal = ENV.action_mask(state, params)[action]
                    code = (state.pos[0] * params.grid_size + state.pos[1]) * 3**params.num_letters + jnp.sum(
                        state.status * 3 ** jnp.arange(params.num_letters))
                    _, state, reward, end, _ = ENV.step_env(jax.random.key(0), state, action, params)
                    return (state, done | end, ret + jnp.where(done, 0.0, reward)), (done, legal, code)
                (_, done, ret), trace = jax.lax.scan(body, (state, False, 0.0), None, params.max_steps)
                return done, ret, trace
            done, returns, (was_done, legal, code) = jax.vmap(episode)(states)
            was_done, legal, code = np.asarray(was_done), np.asarray(legal), np.asarray(code)
            assert np.all(done), name
            assert np.all(legal | was_done), name
            assert np.all(np.asarray(returns) <= optimal + 1e-4), name
            for i in range(len(code)):
                visited = code[i][~was_done[i]]
                assert len(set(visited.tolist())) == len(visited), name


def test_controllers_on_hand_made_states():
    """Dropoff comes before a pickup on the same cell; a delivered letter's offsets are ignored;
    nearest-letter breaks a distance tie toward the lower index; letter-order-detour takes the
    first letter of the innermost ring (1, then 2 rows and columns) first, a farther one only in
    index order."""
    def act(name, pos, pickup, dest, status):
        obs = ENV.get_obs(_state(pos, pickup, dest, status))
        return int(postman.CONTROLLERS[name](obs, len(pickup)))

    for name in postman.CONTROLLERS:
        # letter 0 carried to (2, 2), letter 1 waiting at (2, 2): deliver first
        assert act(name, (2, 2), [(0, 0), (2, 2)], [(2, 2), (4, 4)], [1, 0]) == DROPOFF
        # letter 0 delivered (its destination far south); letter 1 waits to the east
        assert act(name, (2, 0), [(0, 0), (2, 3)], [(4, 0), (0, 3)], [2, 0]) == EAST
    # letters 1 and 2 both 2 away, north and west; letter 0 farther, south
    layout = dict(pos=(2, 2), pickup=[(4, 4), (0, 2), (2, 0)], dest=[(0, 0)] * 3, status=[0, 0, 0])
    assert act("nearest-letter", **layout) == NORTH
    assert act("letter-order", **layout) == SOUTH
    assert act("letter-order-detour", **layout) == SOUTH   # all three within 2 rows and columns: the first
    far = dict(layout, pickup=[(0, 4), (4, 2), (4, 1)], pos=(0, 0))   # letter 0 4 columns east, the others 4 rows south
    assert act("letter-order-detour", **far) == EAST and act("nearest-letter", **far) == EAST
    near = dict(far, pickup=[(0, 4), (1, 1), (4, 1)])   # letter 1 now one row and column away
    assert act("letter-order-detour", **near) == SOUTH and act("letter-order", **near) == EAST
    inner = dict(layout, pickup=[(4, 4), (2, 0), (2, 3)])   # letters 0, 1 two away, letter 2 one: ring 1 first
    assert act("letter-order-detour", **inner) == EAST and act("letter-order", **inner) == SOUTH
