"""benchmarks/postman_greedy.py: its batched greedy runs against a one-state-at-a-time reference."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import postman
from nsac_jax.core.rule_text import Condition, Rule
from nsac_jax.policies.policy import RulePolicy


def _policy(actions, action_mask: bool = True) -> RulePolicy:
    return RulePolicy("Postman-v0", postman.feature_names(3), postman.ACTION_NAMES, actions, action_mask=action_mask)


# South everywhere, north on the bottom row (where south is masked): a two-cell loop from any start.
OSCILLATES = _policy([[Rule(1.0, ())], [Rule(2.0, (Condition(0, ">=", 4.0),))], [], [], [], []])
# Heads for letter 0's pickup cell, picks it up, then heads for its destination and drops it.
FETCHES = _policy([
    [Rule(1.0, (Condition(3, ">=", 1.0), Condition(2, "<=", 0.5))), Rule(1.0, (Condition(5, ">=", 1.0), Condition(2, ">=", 0.5)))],
    [Rule(1.0, (Condition(3, "<=", -1.0), Condition(2, "<=", 0.5))), Rule(1.0, (Condition(5, "<=", -1.0), Condition(2, ">=", 0.5)))],
    [Rule(0.5, (Condition(4, ">=", 1.0), Condition(2, "<=", 0.5))), Rule(0.5, (Condition(6, ">=", 1.0), Condition(2, ">=", 0.5)))],
    [Rule(0.5, (Condition(4, "<=", -1.0), Condition(2, "<=", 0.5))), Rule(0.5, (Condition(6, "<=", -1.0), Condition(2, ">=", 0.5)))],
    [Rule(3.0, ())], [Rule(3.0, ())],
])


# South everywhere, trained without masks: from any start it walks into the bottom edge and stays.
SOUTH = _policy([[Rule(1.0, ())], [], [], [], [], []], action_mask=False)
# Picks up everywhere, without masks: every attempt off a waiting letter's cell fails (-10).
PICKS = _policy([[], [], [], [], [Rule(1.0, ())], []], action_mask=False)


def _reference(policy: RulePolicy, state: postman.EnvState, params) -> dict:
    """One greedy episode, one state at a time, with the mask only for a policy trained with it:
    its return, whether a (cell, statuses) state recurred, failed pickups and dropoffs, moves into
    the edge, and whether every letter was delivered."""
    env, seen, out = postman.Postman(), set(), {"total": 0.0, "cycled": False, "failed": 0, "edge": 0}
    for _ in range(params.max_steps):
        key = (tuple(np.asarray(state.pos)), tuple(np.asarray(state.status)))
        out["cycled"] |= key in seen
        seen.add(key)
        mask = np.asarray(postman.action_mask(state, params)) if policy.action_mask else None
        action = policy.act(np.asarray(env.get_obs(state)), mask)
        before = tuple(np.asarray(state.pos))
        state, reward = postman.apply_action(state, jnp.int32(action), params)
        state = state.replace(time=state.time + 1)
        out["total"] += float(reward)
        out["failed"] += float(reward) == -10
        out["edge"] += action < postman.PICKUP and tuple(np.asarray(state.pos)) == before
        if bool(env.is_terminated(state, params)):
            break
    out["delivered"] = bool(np.all(np.asarray(state.status) == postman.DELIVERED))
    return out


def test_a_two_cell_loop_is_counted_as_a_cycle_in_every_episode():
    from benchmarks import postman_greedy

    _, params = envs.make("Postman-v0")
    state = postman_greedy.start_states(params, 6)
    out = postman_greedy.run(OSCILLATES, params, state, True, np.random.default_rng(0))
    assert out["cycled"].all() and np.all(out["returns"] == -params.max_steps)
    assert out["steps"] == 6 * params.max_steps and out["tied"] == 0
    assert out["edge"] == 0 and out["failed"] == 0 and not out["delivered"].any()  # the mask keeps it off the edge


def test_an_unmasked_policy_runs_without_the_mask_and_its_wasted_actions_are_counted():
    """Trained without masks, south-everywhere walks into the bottom edge (the masked run would
    turn north there) and pickup-everywhere fails wherever no waiting letter lies."""
    from benchmarks import postman_greedy

    _, params = envs.make("Postman-v0")
    state = postman_greedy.start_states(params, 6)
    rows = np.asarray(state.pos)[:, 0]
    south = postman_greedy.run(SOUTH, params, state, True, np.random.default_rng(0))
    assert south["edge"] == int(np.sum(params.max_steps - (params.grid_size - 1 - rows)))
    assert south["failed"] == 0 and south["cycled"].all() and np.all(south["returns"] == -params.max_steps)
    picks = postman_greedy.run(PICKS, params, state, True, np.random.default_rng(0))
    on_a_letter = np.any(np.all(np.asarray(state.pickup) == np.asarray(state.pos)[:, None], axis=-1), axis=-1)
    assert picks["failed"] == 6 * params.max_steps - int(on_a_letter.sum()) and picks["edge"] == 0


@pytest.mark.slow
def test_batched_greedy_runs_match_the_one_state_reference():
    from benchmarks import postman_greedy

    _, params = envs.make("Postman-v0")
    state = postman_greedy.start_states(params, 4)
    for policy in (OSCILLATES, FETCHES, SOUTH, PICKS):
        out = postman_greedy.run(policy, params, state, True, np.random.default_rng(0))
        refs = []
        for i in range(4):
            one = postman.EnvState(pos=state.pos[i], pickup=state.pickup[i], dest=state.dest[i],
                                   status=state.status[i], time=state.time[i])
            refs.append(_reference(policy, one, params))
            assert out["returns"][i] == refs[-1]["total"] and out["cycled"][i] == refs[-1]["cycled"]
            assert out["delivered"][i] == refs[-1]["delivered"]
        assert out["failed"] == sum(r["failed"] for r in refs) and out["edge"] == sum(r["edge"] for r in refs)
    # the fetching policy delivers letter 0 and then loops: its return includes the +20
    assert np.all(postman_greedy.run(FETCHES, params, state, True, np.random.default_rng(0))["returns"] > -params.max_steps)


@pytest.mark.slow
def test_a_controller_row_is_its_own_greedy_and_sampled_run():
    """A controller's row: the same greedy and sampled return (it is deterministic), no mask
    column, and letter-order's episodes deliver every letter with nothing wasted and no cycle."""
    from benchmarks import postman_greedy

    row = postman_greedy.measure(postman_greedy.ControllerRun("letter-order", "Postman-v0"), 8)
    assert row["policy"] == "controller letter-order" and row["masked"] is None
    assert row["greedy_return"] == row["sampled_return"] <= row["optimal_return"]
    assert row["greedy_delivered_episodes"] == 8 and row["greedy_cycle_episodes"] == 0
    assert row["greedy_failed_actions"] == 0 and row["greedy_edge_moves"] == 0
    assert "| `controller letter-order` | Postman-v0 | — |" in postman_greedy.report([row])
