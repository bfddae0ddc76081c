"""The headroom benchmark's table controllers and coordinate ascent (benchmarks/hvac_headroom.py)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from benchmarks.hvac_headroom import (
    CLASSES,
    NUM_ACTIONS,
    combine_improvements,
    coordinate_ascent,
    month_deviations,
    rbc_table,
    table_controller,
)
from envs import hvac


@pytest.mark.parametrize("env_id", ["HVAC-1Zone-v0", "HVAC-5Zone-v0"])
@pytest.mark.parametrize("name", list(CLASSES))
def test_the_rbc_table_is_the_rule_based_controller(env_id, name):
    feature, edges = CLASSES[name]
    env, params = envs.make(env_id)
    names = envs.spec(env_id).feature_names
    obs = jax.vmap(lambda k: env.observation_space(params).sample(k))(jax.random.split(jax.random.key(0), 500))
    obs = obs.at[:, names.index("month")].set(jax.random.randint(jax.random.key(1), (500,), 1, 13).astype(jnp.float32))
    act = table_controller(jnp.asarray(rbc_table(len(edges) + 1)), names, feature, edges)
    np.testing.assert_array_equal(jax.vmap(act)(obs), hvac.rule_based_controller(obs, names))


def test_the_table_bin_counts_the_edges_at_or_below_the_feature():
    names = ("month", "hour")
    table = jnp.arange(12 * 4).reshape(12, 4)
    act = table_controller(table, names, "hour", (6.0, 12.0, 18.0))
    cases = [(1, 0, 0), (1, 5.75, 0), (1, 6, 1), (3, 12, 2), (12, 17.9, 2), (12, 18, 3), (7, 23, 3)]
    for month, hour, expected_bin in cases:
        assert int(act(jnp.asarray([month, hour], jnp.float32))) == (month - 1) * 4 + expected_bin


def test_coordinate_ascent_finds_the_best_table_of_a_separable_score():
    """With a score that is a sum of per-cell values, coordinate ascent must reach the per-cell
    arg-max in one sweep (brute force over each cell) and change nothing in the next."""
    values = np.random.default_rng(0).normal(size=(12, 2, NUM_ACTIONS))
    values[3, 1, :] = 0.0  # a cell where every action ties (e.g. never visited): the start's 8 stays

    def score(tables, keys):
        t = np.asarray(tables)
        return jnp.asarray(values[np.arange(12)[:, None], np.arange(2)[None, :], t].sum(axis=(1, 2)))

    start = rbc_table(2)
    table, best, start_score, changes = coordinate_ascent(score, start, None, sweeps=3)
    expected = values.argmax(axis=-1)
    expected[3, 1] = start[3, 1]
    np.testing.assert_array_equal(table, expected)
    assert best == pytest.approx(values.max(axis=-1).sum())
    assert start_score == pytest.approx(values[np.arange(12)[:, None], np.arange(2)[None, :], start].sum())
    assert changes[-1] == 0 and len(changes) == 2
    again, _, _, changes = coordinate_ascent(score, table, None, sweeps=3)
    np.testing.assert_array_equal(again, table)
    assert changes == [0]
    *_, changes = coordinate_ascent(score, start, None, sweeps=1)
    assert len(changes) == 1 and changes[0] > 0


def test_month_deviations_change_one_month_by_one_action():
    rbc = rbc_table(1)[:, 0]
    rows = month_deviations()
    assert rows[0][0] == "RBC" and (rows[0][1] == rbc).all()
    assert len(rows) == 1 + 24  # both RBC actions (4 and 8) have both neighbours
    for _, table in rows[1:]:
        diff = np.flatnonzero(table != rbc)
        assert len(diff) == 1 and abs(int(table[diff[0]]) - int(rbc[diff[0]])) == 1


def test_combining_improvements_takes_the_best_improving_deviation_of_each_month():
    rows = month_deviations()
    tables = [t for _, t in rows]
    returns = [-100.0] + [-110.0] * (len(rows) - 1)
    labels = [label for label, _ in rows]
    april_down = labels.index("month 4: action 7 (heat19_cool23.25)")
    april_up = labels.index("month 4: action 9 (heat21_cool23.25)")
    july = labels.index("month 7: action 5 (heat17_cool25)")
    returns[april_down], returns[april_up], returns[july] = -99.0, -98.0, -99.5
    combined = combine_improvements(tables, returns)
    expected = tables[0].copy()
    expected[3], expected[6] = 9, 5
    np.testing.assert_array_equal(combined, expected)
    np.testing.assert_array_equal(combine_improvements(tables, [-100.0] + [-100.0] * (len(rows) - 1)), tables[0])
