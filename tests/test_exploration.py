"""Count-based exploration bonus: the hash and the counts against pure-Python references, the
trainer's running counts, validation."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsac_jax.learning.config import NSACConfig
from nsac_jax.learning.exploration import bonus_scale, cell_bucket, count_bonus
from nsac_jax.learning.nsac import make_trainer
from nsac_jax.util.hashing import fnv1a

FAST = dict(critic_epochs=1, critic_minibatches=2, num_thresholds=4, newton_steps=2)


def _fnv_reference(codes) -> int:
    h = 2166136261
    for c in codes:
        h = ((h ^ (int(c) & 0xFFFFFFFF)) * 16777619) & 0xFFFFFFFF
    return h


@given(st.lists(st.lists(st.integers(-50, 50), min_size=3, max_size=3), min_size=1, max_size=20))
@settings(max_examples=30, deadline=None)
def test_fnv1a_matches_pure_python_in_numpy_and_jax(rows):
    codes = np.asarray(rows, np.int32)
    expected = [_fnv_reference(r) for r in rows]
    assert [int(h) for h in fnv1a(codes, np)] == expected
    assert [int(h) for h in np.asarray(fnv1a(jnp.asarray(codes)))] == expected


@given(st.integers(0, 2**31 - 1), st.sampled_from([1.0, 0.5, 2.0]), st.sampled_from([7, 64, 4096]))
@settings(max_examples=25, deadline=None)
def test_count_bonus_matches_a_dict_of_counts_over_successive_rollouts(seed, bin_width, buckets):
    rng = np.random.default_rng(seed)
    counts = jnp.zeros(buckets, jnp.float32)
    reference: dict[int, int] = {}
    coef = 0.3
    for _ in range(3):  # three rollouts [S=4, E=3, d=2] of few distinct states
        obs = rng.integers(-2, 3, (4, 3, 2)).astype(np.float32) * rng.choice([0.5, 1.0])
        counts, bonus = count_bonus(counts, jnp.asarray(obs), coef, bin_width)
        keys = [_fnv_reference(np.floor(o / bin_width).astype(np.int64)) % buckets for o in obs.reshape(-1, 2)]
        for k in keys:
            reference[k] = reference.get(k, 0) + 1
        expected = np.asarray([coef / math.sqrt(reference[k]) for k in keys]).reshape(4, 3)
        np.testing.assert_allclose(np.asarray(bonus), expected, rtol=1e-6)
        np.testing.assert_array_equal(np.asarray(cell_bucket(jnp.asarray(obs), bin_width, buckets)).reshape(-1), keys)
    dense = np.zeros(buckets)
    for k, n in reference.items():
        dense[k] = n
    np.testing.assert_array_equal(np.asarray(counts), dense)


@given(st.integers(0, 2**31 - 1), st.sampled_from([7, 4096]))
@settings(max_examples=20, deadline=None)
def test_pair_counts_match_a_dict_keyed_by_state_and_action(seed, buckets):
    """With actions the counted key is (cell codes..., action): one state tried with two actions
    is two cells, and each transition's bonus is that pair's count after the rollout."""
    rng = np.random.default_rng(seed)
    counts = jnp.zeros(buckets, jnp.float32)
    reference: dict[int, int] = {}
    for _ in range(2):
        obs = rng.integers(-1, 2, (5, 2, 2)).astype(np.float32)
        actions = rng.integers(0, 3, (5, 2))
        counts, bonus = count_bonus(counts, jnp.asarray(obs), 1.5, 1.0, jnp.asarray(actions, jnp.int32))
        keys = [_fnv_reference([*o.astype(np.int64), a]) % buckets for o, a in zip(obs.reshape(-1, 2), actions.reshape(-1))]
        for k in keys:
            reference[k] = reference.get(k, 0) + 1
        np.testing.assert_allclose(np.asarray(bonus).ravel(), [1.5 / math.sqrt(reference[k]) for k in keys], rtol=1e-6)
    assert float(counts.sum()) == 20


def test_one_state_with_two_actions_is_counted_apart():
    obs = jnp.zeros((4, 1, 1))
    _, state_bonus = count_bonus(jnp.zeros(64), obs, 1.0, 1.0)
    _, pair_bonus = count_bonus(jnp.zeros(64), obs, 1.0, 1.0, jnp.array([[0], [1], [1], [1]]))
    np.testing.assert_allclose(np.asarray(state_bonus).ravel(), [0.5] * 4)
    np.testing.assert_allclose(np.asarray(pair_bonus).ravel(), [1.0] + [1 / math.sqrt(3)] * 3, rtol=1e-6)


def test_known_counts_on_a_toy_trajectory():
    # one env, states 0, 0, 1, 0 then 1, 1: bonus 1/sqrt of the count after the rollout's own visits
    counts = jnp.zeros(2**10, jnp.float32)
    counts, bonus = count_bonus(counts, jnp.array([[[0.0]], [[0.0]], [[1.0]], [[0.0]]]), 2.0, 1.0)
    np.testing.assert_allclose(np.asarray(bonus).ravel(), [2 / math.sqrt(3)] * 2 + [2.0, 2 / math.sqrt(3)], rtol=1e-6)
    counts, bonus = count_bonus(counts, jnp.array([[[1.0]], [[1.0]]]), 2.0, 1.0)
    np.testing.assert_allclose(np.asarray(bonus).ravel(), [2 / math.sqrt(3)] * 2, rtol=1e-6)
    assert float(counts.sum()) == 6


def test_trainer_counts_every_reached_state_across_updates(tiny):
    unbounded = dict(max_kl=0.0, max_kl_refit=False, trust_states=0)  # Postman-Fixed-v0's preset has the bound
    trainer = make_trainer(NSACConfig(env="Postman-Fixed-v0", count_bonus=0.5, count_actions=False, count_buckets=512,
                                      **unbounded, **tiny(2, **FAST)))
    unbonused = NSACConfig(env="Postman-Fixed-v0", count_bonus=0.0, count_actions=False, **unbounded, **tiny(2, **FAST))
    assert make_trainer(unbonused).init(jax.random.key(0)).visit_counts.shape == (1,)
    update = jax.jit(trainer.update)
    state = trainer.init(jax.random.key(0))
    assert state.visit_counts.shape == (512,)
    for u in (1, 2):
        state, metrics = update(state)
        assert float(state.visit_counts.sum()) == u * trainer.config.steps_per_update
        assert float(metrics["reward_max"]) in (-1.0, 20.0, 40.0, 60.0)  # the env's reward, without the bonus


@pytest.mark.parametrize("decay_from, update, scale", [(1.0, 7, 1.0), (0.5, 1, 1.0), (0.5, 5, 0.8), (0.0, 9, 0.0)])
def test_trainer_counts_state_action_pairs_of_the_rollout(tiny, decay_from, update, scale):
    """count_actions: the counts hold the (obs, action) pairs of the rollout (not next_obs), and
    the bonus is ``5 * scale / sqrt(n)``, ``scale`` the annealing's factor at ``update`` of 10."""
    config = NSACConfig(env="Postman-Fixed-v0", count_bonus=5.0, count_actions=True, count_buckets=4096, max_kl=0.0,
                        max_kl_refit=False, trust_states=0, count_bonus_decay_from=decay_from, **tiny(10, **FAST))
    assert config.num_updates == 10
    trainer = make_trainer(config)
    state = trainer.init(jax.random.key(3)).replace(update=update)
    _, traj, env_reward, after = jax.jit(trainer.rollout)(jax.random.key(4), state)
    buckets = np.asarray(cell_bucket(traj.obs, 1.0, 4096, traj.action)).ravel()
    np.testing.assert_array_equal(np.asarray(after.visit_counts), np.bincount(buckets, minlength=4096))
    np.testing.assert_allclose(np.asarray(traj.reward - env_reward).ravel(),
                               5.0 * scale / np.sqrt(np.bincount(buckets, minlength=4096)[buckets]), rtol=1e-6, atol=1e-7)


@given(st.integers(0, 999), st.integers(1, 1000), st.floats(0.0, 1.0))
@settings(max_examples=200, deadline=None)
def test_bonus_scale_is_one_then_falls_linearly_to_zero_at_the_last_update(update, num_updates, decay_from):
    update = min(update, num_updates - 1)
    done = (update + 1) / num_updates  # fraction of the run after this update
    if decay_from == 1.0 or done <= decay_from:
        expected = 1.0
    else:
        expected = (1.0 - done) / (1.0 - decay_from)
    assert float(bonus_scale(jnp.int32(update), num_updates, decay_from)) == pytest.approx(expected, abs=1e-6)
    if update == num_updates - 1 and decay_from < 1.0:
        assert float(bonus_scale(jnp.int32(update), num_updates, decay_from)) == 0.0


def test_count_fields_are_validated():
    with pytest.raises(ValueError, match="count_bonus"):
        make_trainer(NSACConfig(count_bonus=-1.0))
    with pytest.raises(ValueError, match="count_bin"):
        make_trainer(NSACConfig(count_bin=0.0))
    with pytest.raises(ValueError, match="count_buckets"):
        make_trainer(NSACConfig(count_buckets=0))
    for bad in (1.5, -0.1, float("nan"), True):
        with pytest.raises(ValueError, match=r"^count_bonus_decay_from: expected a number in \[0.0, 1.0\]"):
            make_trainer(NSACConfig(count_bonus_decay_from=bad))
    assert "count_bonus_decay_from" not in NSACConfig().to_dict()  # stored cells' settings stay comparable
    assert NSACConfig(count_bonus=1.0, count_bonus_decay_from=0.5).to_dict()["count_bonus_decay_from"] == 0.5
    with pytest.raises(ValueError, match="^count_bonus_decay_from: anneals the count bonus; set count_bonus > 0"):
        make_trainer(NSACConfig(count_bonus_decay_from=0.5))
    with pytest.raises(ValueError, match="count_actions"):
        make_trainer(NSACConfig(count_actions=True))
    with pytest.raises(ValueError, match="count_actions"):
        make_trainer(NSACConfig(count_bonus=1.0, count_actions=1))
    with pytest.raises(ValueError, match="count_features"):
        make_trainer(NSACConfig(env="Postman-v0", count_features=("letter9_status",)))
    statuses = tuple(f"letter{i}_status" for i in range(3))
    assert make_trainer(NSACConfig(env="Postman-v0", count_features=statuses)).count_columns.tolist() == [2, 7, 12]


def test_mountaincar_preset_counts_on_a_fine_grid_and_an_explicit_value_wins():
    preset = NSACConfig(env="MountainCar-v0")
    assert (preset.count_bonus, preset.count_bin) == (0.5, 0.01)
    assert (NSACConfig(env="CartPole-v1").count_bonus, NSACConfig(env="CartPole-v1").count_bin) == (0.0, 1.0)
    assert NSACConfig(env="MountainCar-v0", count_bonus=0.0, count_bin=0.1).count_bin == 0.1
