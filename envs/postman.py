"""Postman-v0: a jittable multi-letter pick-up-and-deliver grid task (Dietterich's Taxi, L letters).

A postman walks a G x G grid. Each of L letters has a pickup cell and a different destination
cell; its status is 0 (waiting), 1 (carried) or 2 (delivered).

- reset: the postman's cell is uniform over the grid; each letter's (pickup, destination) is
  uniform over ordered pairs of distinct cells (the law of redrawing independent uniform cells
  until they differ); every letter waits.
- actions: 0 south (row+1), 1 north (row-1), 2 east (col+1), 3 west (col-1), each clamped at
  the grid edge, reward -1; 4 pickup: every waiting letter whose pickup cell is the postman's
  cell becomes carried, reward -1 if at least one was picked up, else -10; 5 dropoff: every
  carried letter whose destination is the postman's cell is delivered, +20 per letter, or -10
  if none was.
- the episode terminates when every letter is delivered and is truncated after ``max_steps``.
- observation float32 ``(2 + 5L,)``: ``[row, col]``, then per letter
  ``[status, pickup_row - row, pickup_col - col, dest_row - row, dest_col - col]``.
- action mask (``action_mask(state, params) -> [6] bool``, and ``info["action_mask"]`` of every
  step, for the returned observation, as gymnasium's Taxi-v3): a move is legal unless it would
  leave the grid (edge moves are masked: they only cost -1); pickup only where a waiting
  letter's pickup cell is the postman's cell; dropoff only where a carried letter's destination
  is. ``info["final_action_mask"]`` is the mask of ``info["final_observation"]``. Masked actions
  are never optimal (each is a no-op costing at least 1), so masks leave the optimum unchanged.

``Postman-Fixed-v0`` (``EnvParams(layout=FIXED_LAYOUT)``) has the same rules on one fixed layout;
only the postman's start cell is drawn. ``optimal_return`` gives the exact optimal return,
averaged over sampled layouts, or over every start cell of a fixed layout.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct
from gymnax.environments import environment, spaces

ACTION_NAMES = ("south", "north", "east", "west", "pickup", "dropoff")
SOUTH, NORTH, EAST, WEST, PICKUP, DROPOFF = range(6)
# (row, col) displacement of each action.
_MOVES = jnp.array([[1, 0], [-1, 0], [0, 1], [0, -1], [0, 0], [0, 0]], jnp.int32)

WAITING, CARRIED, DELIVERED = 0, 1, 2

# Postman-Fixed-v0's letters, (pickup_row, pickup_col, dest_row, dest_col) on the 5 x 5 grid:
# listed, not drawn. Taxi's four stops R (0, 0), G (0, 4), Y (4, 0), B (4, 3) and the centre.
FIXED_LAYOUT = ((0, 0, 4, 3), (0, 4, 2, 2), (4, 0, 0, 4))


def num_letters_of(obs_dim: int) -> int:
    """L of an observation of ``obs_dim = 2 + 5 L`` entries."""
    return (obs_dim - 2) // 5


def feature_names(num_letters: int) -> tuple[str, ...]:
    """Names of the ``2 + 5 * num_letters`` observation entries."""
    per_letter = ("status", "pickup_drow", "pickup_dcol", "dest_drow", "dest_dcol")
    return ("row", "col") + tuple(
        f"letter{i}_{name}" for i in range(num_letters) for name in per_letter
    )


@struct.dataclass
class EnvState(environment.EnvState):
    """Postman position and letters (L = ``num_letters``), all int32.

    pos: ``(2,)`` row, col. pickup, dest: ``(L, 2)`` cells. status: ``(L,)`` 0/1/2.
    time: ``()`` steps taken in this episode.
    """

    pos: jax.Array
    pickup: jax.Array
    dest: jax.Array
    status: jax.Array
    time: int


@struct.dataclass
class EnvParams:
    """Grid side G, number of letters L (static: it fixes array shapes) and time limit.

    ``layout`` (static): empty for a random layout per episode, else one
    ``(pickup_row, pickup_col, dest_row, dest_col)`` per letter, the same every episode.
    """

    grid_size: int = 5
    num_letters: int = struct.field(pytree_node=False, default=3)
    max_steps: int = 200
    layout: tuple[tuple[int, int, int, int], ...] = struct.field(pytree_node=False, default=())

    @property
    def max_steps_in_episode(self) -> int:
        """gymnax's name for the time limit (read-only alias of ``max_steps``)."""
        return self.max_steps


def apply_action(
    state: EnvState, action: jax.Array, params: EnvParams
) -> tuple[EnvState, jax.Array]:
    """Move or handle letters; returns ``(next_state, reward float32 ())``, ``time`` unchanged."""
    pos = jnp.clip(state.pos + _MOVES[action], 0, params.grid_size - 1)
    at_pickup = jnp.all(state.pickup == state.pos, axis=-1)
    at_dest = jnp.all(state.dest == state.pos, axis=-1)
    picked = (action == PICKUP) & (state.status == WAITING) & at_pickup
    dropped = (action == DROPOFF) & (state.status == CARRIED) & at_dest
    status = jnp.where(picked, CARRIED, jnp.where(dropped, DELIVERED, state.status))
    num_dropped = jnp.sum(dropped)
    reward = jnp.where(
        action == PICKUP,
        jnp.where(jnp.any(picked), -1.0, -10.0),
        jnp.where(action == DROPOFF, jnp.where(num_dropped > 0, 20.0 * num_dropped, -10.0), -1.0),
    )
    return state.replace(pos=pos, status=status), reward.astype(jnp.float32)


def action_mask(state: EnvState, params: EnvParams) -> jax.Array:
    """Legal actions of ``state`` (bool ``[6]``; batch with ``vmap``): moves that stay on the
    grid, pickup where a waiting letter's pickup cell is here, dropoff where a carried letter's
    destination is here."""
    target = state.pos + _MOVES[:PICKUP]
    on_grid = jnp.all((target >= 0) & (target < params.grid_size), axis=-1)
    here_pickup = jnp.all(state.pickup == state.pos, axis=-1) & (state.status == WAITING)
    here_dest = jnp.all(state.dest == state.pos, axis=-1) & (state.status == CARRIED)
    return jnp.concatenate([on_grid, jnp.stack([jnp.any(here_pickup), jnp.any(here_dest)])])


def _below(words: jax.Array, n: int | jax.Array) -> jax.Array:
    """int32 in ``[0, n)`` from uniform uint32 ``words`` (any shape): off uniform by < n / 2**32."""
    return (words % jnp.asarray(n, jnp.uint32)).astype(jnp.int32)


class Postman(environment.Environment[EnvState, EnvParams]):
    """Postman-v0 as a gymnax environment (semantics in the module docstring)."""

    @property
    def default_params(self) -> EnvParams:
        return EnvParams()

    def step_env(
        self, key: jax.Array, state: EnvState, action: int | jax.Array, params: EnvParams
    ) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, dict[Any, Any]]:
        """Returns ``(obs (2 + 5L,), state, reward (), terminated (), info)``; deterministic.
        ``info["final_action_mask"]`` is the mask of the stepped state (before any auto-reset)."""
        state, reward = apply_action(state, action, params)
        state = state.replace(time=state.time + 1)
        info = {"final_action_mask": action_mask(state, params)}
        return self.get_obs(state), state, reward, self.is_terminated(state, params), info

    def step(self, key, state, action, params=None):
        """gymnax's auto-resetting step, with ``info["action_mask"]`` ``[6]`` of the returned
        state (the new episode's first state after a reset)."""
        params = self.default_params if params is None else params
        obs, state, reward, terminated, truncated, info = super().step(key, state, action, params)
        return obs, state, reward, terminated, truncated, {**info, "action_mask": action_mask(state, params)}

    def action_mask(self, state: EnvState, params: EnvParams) -> jax.Array:
        """Legal actions of ``state``: bool ``[6]`` (see :func:`action_mask`)."""
        return action_mask(state, params)

    def reset_env(self, key: jax.Array, params: EnvParams) -> tuple[jax.Array, EnvState]:
        """Random postman cell and letter layout (``params.layout`` where fixed); returns
        ``(obs (2 + 5L,), state)``."""
        num_cells = params.grid_size * params.grid_size
        words = jax.random.bits(key, (1 + 2 * params.num_letters,), jnp.uint32)
        pos = _below(words[0], num_cells)
        pickup = _below(words[1 : 1 + params.num_letters], num_cells)
        dest = (pickup + 1 + _below(words[1 + params.num_letters :], num_cells - 1)) % num_cells
        pickup = jnp.stack(jnp.divmod(pickup, params.grid_size), axis=-1)
        dest = jnp.stack(jnp.divmod(dest, params.grid_size), axis=-1)
        if params.layout:
            fixed = jnp.asarray(params.layout, jnp.int32).reshape(params.num_letters, 4)
            pickup, dest = fixed[:, :2], fixed[:, 2:]
        state = EnvState(
            pos=jnp.stack(jnp.divmod(pos, params.grid_size)),
            pickup=pickup,
            dest=dest,
            status=jnp.zeros(params.num_letters, jnp.int32),
            time=jnp.int32(0),
        )
        return self.get_obs(state), state

    def get_obs(self, state: EnvState, params=None, key=None) -> jax.Array:
        """float32 ``(2 + 5L,)``: position, then per letter status and offsets to its cells."""
        letters = jnp.concatenate(
            [state.status[:, None], state.pickup - state.pos, state.dest - state.pos], axis=1
        )
        return jnp.concatenate([state.pos, letters.reshape(-1)]).astype(jnp.float32)

    def is_terminated(self, state: EnvState, params: EnvParams) -> jax.Array:
        """Every letter delivered (bool ``()``)."""
        return jnp.all(state.status == DELIVERED)

    @property
    def name(self) -> str:
        return "Postman-v0"

    @property
    def num_actions(self) -> int:
        return 6

    def action_space(self, params: EnvParams | None = None) -> spaces.Discrete:
        return spaces.Discrete(6)

    def observation_space(self, params: EnvParams) -> spaces.Box:
        """Bounds: position 0..G-1, status 0..2, offsets -(G-1)..G-1."""
        g = params.grid_size - 1
        low = [0.0, 0.0] + [0.0, -g, -g, -g, -g] * params.num_letters
        high = [g, g] + [2.0, g, g, g, g] * params.num_letters
        shape = (2 + 5 * params.num_letters,)
        return spaces.Box(jnp.array(low), jnp.array(high), shape, jnp.float32)


# ---------------------------------------------------------------------------------------------
# Exact optimal return: finite-horizon dynamic programming over (cell, letter statuses).


def _all_states(layout: EnvState, params: EnvParams) -> EnvState:
    """Every (cell, statuses) combination on ``layout``'s letters, batched ``(G*G * 3**L,)``.

    Index ``s = cell * 3**L + sum_i status_i * 3**i`` with ``cell = row * G + col``.
    """
    num_codes = 3**params.num_letters
    index = jnp.arange(params.grid_size**2 * num_codes)
    cell, code = jnp.divmod(index, num_codes)
    status = (code[:, None] // 3 ** jnp.arange(params.num_letters)) % 3
    batch = index.shape[0]
    return EnvState(
        pos=jnp.stack(jnp.divmod(cell, params.grid_size), axis=-1),
        pickup=jnp.broadcast_to(layout.pickup, (batch, params.num_letters, 2)),
        dest=jnp.broadcast_to(layout.dest, (batch, params.num_letters, 2)),
        status=status.astype(jnp.int32),
        time=jnp.zeros(batch, jnp.int32),
    )


def _state_index(state: EnvState, params: EnvParams) -> jax.Array:
    """Index of ``state`` in ``_all_states`` (int32, batch shape of ``state.status[..., 0]``)."""
    cell = state.pos[..., 0] * params.grid_size + state.pos[..., 1]
    code = jnp.sum(state.status * 3 ** jnp.arange(params.num_letters), axis=-1)
    return cell * 3**params.num_letters + code


def _optimal_value(state: EnvState, params: EnvParams) -> jax.Array:
    """Optimal return (float32 ``()``) from one unbatched ``state``, ``max_steps - time`` left."""
    states = _all_states(state, params)
    actions = jnp.arange(6)
    successors, rewards = jax.vmap(
        lambda s: jax.vmap(lambda a: apply_action(s, a, params))(actions)
    )(states)  # batched (num_states, 6)
    nxt = _state_index(successors, params)
    ends = jnp.all(successors.status == DELIVERED, axis=-1)
    finished = jnp.all(states.status == DELIVERED, axis=-1)

    def backup(value):
        best = jnp.max(rewards + jnp.where(ends, 0.0, value[nxt]), axis=1)
        return jnp.where(finished, 0.0, best)

    # value_k = optimal return with k steps left; it stops changing once k covers every plan.
    def unfinished(carry):
        k, value, previous = carry
        return (k < params.max_steps - state.time) & jnp.any(value != previous)

    def iterate(carry):
        k, value, _ = carry
        return k + 1, backup(value), value

    zero = jnp.zeros(nxt.shape[0], jnp.float32)
    _, value, _ = jax.lax.while_loop(
        unfinished, iterate, (jnp.int32(0), zero, jnp.full_like(zero, jnp.nan))
    )
    return value[_state_index(state, params)]


@functools.partial(jax.jit, static_argnums=0)
def optimal_values(params: EnvParams, states: EnvState) -> jax.Array:
    """Exact optimal return from each of a batch of states ``(B,)`` (float32 ``(B,)``).

    Finite-horizon dynamic programming over (cell, letter statuses) with the states'
    remaining ``max_steps - time`` steps, so truncation is accounted for. ``params`` is
    static (hashable, plain Python numbers).
    """
    return jax.lax.map(lambda s: _optimal_value(s, params), states, batch_size=64)


def fixed_start_states(params: EnvParams) -> EnvState:
    """Every first state of a fixed layout: one per start cell, batched ``(G*G,)``."""
    cells = jnp.arange(params.grid_size**2)
    fixed = jnp.asarray(params.layout, jnp.int32).reshape(params.num_letters, 4)
    batch = (cells.shape[0], params.num_letters, 2)
    return EnvState(
        pos=jnp.stack(jnp.divmod(cells, params.grid_size), axis=-1),
        pickup=jnp.broadcast_to(fixed[:, :2], batch),
        dest=jnp.broadcast_to(fixed[:, 2:], batch),
        status=jnp.zeros(batch[:2], jnp.int32),
        time=jnp.zeros(cells.shape[0], jnp.int32),
    )


def optimal_return(params: EnvParams, key: jax.Array, num_layouts: int = 1000) -> float:
    """Mean exact optimal return over ``num_layouts`` layouts drawn by ``reset``; with a fixed
    ``params.layout``, the exact mean over every (uniform) start cell, ``key`` unused."""
    if params.layout:
        return float(jnp.mean(optimal_values(params, fixed_start_states(params))))
    keys = jax.random.split(key, num_layouts)
    _, states = jax.vmap(Postman().reset_env, in_axes=(0, None))(keys, params)
    return float(jnp.mean(optimal_values(params, states)))


# ---------------------------------------------------------------------------------------------
# Reference controllers: hand-written policies on the observation, for imitation and as baselines.


def _letter_targets(obs: jax.Array, num_letters: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Per letter of observations ``obs [..., 2 + 5L]``: its next cell's offset ``[..., L, 2]``
    (the pickup cell while waiting, the destination while carried), whether it is unfinished
    ``[..., L]`` and whether the postman can hand it now ``[..., L]`` (pickup or dropoff here)."""
    letters = obs[..., 2:].reshape(obs.shape[:-1] + (num_letters, 5))
    status = letters[..., 0]
    offset = jnp.where((status == WAITING)[..., None], letters[..., 1:3], letters[..., 3:5])
    unfinished = status != DELIVERED
    here = unfinished & jnp.all(offset == 0, axis=-1)
    return offset, unfinished, here


def _controller(obs: jax.Array, num_letters: int, choose) -> jax.Array:
    """Dropoff where a carried letter's destination is here (before a pickup on the same cell),
    else pickup where a waiting letter's pickup cell is, else one move toward the letter
    ``choose(offset [..., L, 2], open [..., L]) -> [...]`` picks among the open ones (unfinished,
    next cell elsewhere), rows first, then columns. -> int32 actions ``[...]``; where every letter
    is delivered (the episode has ended) the action is arbitrary."""
    offset, unfinished, here = _letter_targets(obs, num_letters)
    carried = obs[..., 2::5][..., :num_letters] == CARRIED
    letter = choose(offset, unfinished & ~here)
    step = jnp.take_along_axis(offset, letter[..., None, None], axis=-2)[..., 0, :]
    move = jnp.where(step[..., 0] > 0, SOUTH, jnp.where(step[..., 0] < 0, NORTH,
                                                        jnp.where(step[..., 1] > 0, EAST, WEST)))
    return jnp.where(jnp.any(here & carried, axis=-1), DROPOFF,
                     jnp.where(jnp.any(here, axis=-1), PICKUP, move)).astype(jnp.int32)


def letter_order_controller(obs: jax.Array, num_letters: int) -> jax.Array:
    """Letters in index order: hand (pickup or dropoff) where possible, else move toward the
    lowest-index unfinished letter's next cell, rows first. It never tries an illegal pickup or
    dropoff nor leaves the grid, and never cycles (each move shortens the chosen letter's route).
    ``obs [..., 2 + 5L]`` -> int32 actions ``[...]``. An additive rule ensemble can say it: per
    move and letter, one rule "status_i tests and offset_i's sign", weights falling by letter."""
    return _controller(obs, num_letters, lambda offset, open_: jnp.argmax(open_, axis=-1))


def nearest_letter_controller(obs: jax.Array, num_letters: int) -> jax.Array:
    """As :func:`letter_order_controller`, but toward the unfinished letter whose next cell is
    nearest (Manhattan distance; ties to the lower index). It compares sums of absolute offsets
    across letters, which no single threshold test does. ``obs [..., 2 + 5L]`` -> int32 ``[...]``."""
    def nearest(offset, open_):
        distance = jnp.sum(jnp.abs(offset), axis=-1)
        return jnp.argmin(jnp.where(open_, distance, jnp.inf), axis=-1)

    return _controller(obs, num_letters, nearest)


DETOUR_RADIUS = 2


def detour_controller(obs: jax.Array, num_letters: int, radius: int = DETOUR_RADIUS) -> jax.Array:
    """As :func:`letter_order_controller`, but letters near the postman go first: the first
    letter (index order) whose next cell is within 1 row and 1 column, else within 2, ... up to
    ``radius``, else the first unfinished letter. Each ring is a box test on one letter's offsets,
    so a rule ensemble can say it: per move, letter, status and ring, "status_i tests, the offset's
    row in [1, r], its column in [-r, r]", the inner rings weighing more, and every ring more than
    the letter-order rules. Never cycles: the chosen letter's ring never widens before it is
    handed. ``obs [..., 2 + 5L]`` -> int32 ``[...]``."""
    def nearest_ring_then_in_order(offset, open_):
        ring = jnp.where(open_, jnp.max(jnp.abs(offset), axis=-1), jnp.inf)   # Chebyshev distance
        key = jnp.where(ring <= radius, ring, radius + 1)   # beyond the radius: one ring
        return jnp.argmin(jnp.where(open_, key, jnp.inf), axis=-1)   # ties: the lower index

    return _controller(obs, num_letters, nearest_ring_then_in_order)


CONTROLLERS = {"letter-order": letter_order_controller, "letter-order-detour": detour_controller,
               "nearest-letter": nearest_letter_controller}
