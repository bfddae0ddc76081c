"""Blackjack-v1: agreement with gymnasium card for card and in distribution, and the exact DP."""

import functools

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.envs.toy_text import blackjack as gym_blackjack

import envs
from envs import blackjack

RULES = [
    pytest.param(blackjack.EnvParams(sab=True), id="sab"),
    pytest.param(blackjack.EnvParams(), id="plain"),
    pytest.param(blackjack.EnvParams(natural=True), id="natural"),
]
SUMS = np.arange(22)[:, None, None] * np.ones(blackjack.POLICY_SHAPE)
FIXED_POLICIES = {  # hit probability per observation, and the exact value from REFERENCE.md
    "stick>=17": ((SUMS < 17).astype(float), -0.075852),
    "stick>=20": ((SUMS < 20).astype(float), -0.350111),
    "uniform": (np.full(blackjack.POLICY_SHAPE, 0.5), -0.394175),
}
play = jax.jit(blackjack.play)
deal = jax.jit(blackjack.deal)


def test_registration():
    env, params = envs.make("Blackjack-v1")
    assert isinstance(env, blackjack.Blackjack)
    assert (params.sab, params.natural) == (True, False)
    assert (env.default_params.sab, env.default_params.natural) == (False, False)
    spec = envs.spec("Blackjack-v1")
    assert spec.feature_names == ("player_sum", "dealer_card", "usable_ace")
    assert spec.action_names == ("stick", "hit")
    assert "Blackjack-v1" in envs.list_envs()


def test_card_distribution():
    cards = np.asarray(blackjack.draw_cards(jax.random.key(0), (200_000,)))
    freq = np.bincount(cards, minlength=11)[1:] / cards.size
    expected = blackjack.CARD_PROBS[1:]
    assert np.all(np.abs(freq - expected) < 4 * np.sqrt(expected * (1 - expected) / cards.size))


@functools.cache
def _max_dealer_draws(hard: int, ace: bool) -> int:
    value = hard + 10 if ace and hard + 10 <= 21 else hard
    if value >= 17:
        return 0
    return 1 + max(_max_dealer_draws(hard + c, ace or c == 1) for c in range(1, 11))


def test_dealer_never_needs_more_cards_than_given():
    worst = max(_max_dealer_draws(a + b, 1 in (a, b)) for a in range(1, 11) for b in range(1, 11))
    assert worst == blackjack.MAX_DEALER_DRAWS


def _episode_cards(rng: np.random.Generator) -> list[int]:
    return list(rng.choice(np.arange(1, 11), size=60, p=blackjack.CARD_PROBS[1:]))


CRAFTED = [  # (dealer's two, player's two, then the rest; how many times the player hits)
    ([1, 1, 2, 3] + [1, 1, 1, 1, 6, 1, 1, 1, 1, 1] + [10] * 30, 0),  # dealer draws 10 cards
    ([1, 10, 10, 1] + [10] * 36, 0),  # both naturals
    ([10, 1, 1, 10] + [10] * 36, 0),  # both naturals, other order
    ([9, 9, 1, 10] + [2] * 36, 0),  # player natural, dealer 18
    ([10, 6, 10, 1] + [5] * 36, 0),  # player natural, dealer reaches 21 with three cards
    ([10, 6, 1, 10] + [6] * 36, 0),  # player natural, dealer busts
    ([10, 6, 1, 10] + [10, 5] * 18, 1),  # a natural that hits is no longer one
    ([1, 6, 10, 7] + [10] * 36, 0),  # dealer stands on soft 17
    ([1, 5, 1, 1] + [1] * 36, 3),  # two aces for the player, soft hands everywhere
]


@pytest.mark.parametrize("params", RULES)
def test_same_cards_same_episodes_as_gymnasium(params, monkeypatch):
    """Drive gymnasium and our env with one card sequence and the same actions."""
    deck: list[int] = []
    monkeypatch.setattr(gym_blackjack, "draw_card", lambda np_random: int(deck.pop(0)))
    gym_env = gymnasium.make("Blackjack-v1", sab=bool(params.sab), natural=bool(params.natural))
    rng = np.random.default_rng(0)
    random_hands = [(_episode_cards(rng), None) for _ in range(150)]
    for episode, (cards, num_hits) in enumerate(CRAFTED + random_hands):
        deck[:] = cards
        gym_obs, _ = gym_env.reset(seed=episode)
        state = deal(jnp.array(cards[:4]))
        used = 4
        for step in range(30):
            assert tuple(blackjack.Blackjack().get_obs(state).astype(int).tolist()) == gym_obs
            hit = int(rng.random() < 0.5) if num_hits is None else int(step < num_hits)
            window = jnp.array(cards[used : used + blackjack.MAX_DEALER_DRAWS])
            gym_obs, gym_reward, gym_term, gym_trunc, _ = gym_env.step(hit)
            state, reward, terminated = play(state, jnp.int32(hit), window, params)
            used = len(cards) - len(deck)
            assert float(reward) == gym_reward, (episode, step)
            assert bool(terminated) == gym_term and not gym_trunc
            if gym_term:
                break
        assert tuple(blackjack.Blackjack().get_obs(state).astype(int).tolist()) == gym_obs


def _policy_action(policy, key, obs):
    """Hit probabilities ``(22, 11, 2)`` looked up at observations ``(N, 3)``, then sampled."""
    index = jnp.minimum(obs.astype(jnp.int32), jnp.array([21, 10, 1]))
    prob = jnp.asarray(policy)[index[:, 0], index[:, 1], index[:, 2]]
    return (jax.random.uniform(key, prob.shape) < prob).astype(jnp.int32)


@functools.partial(jax.jit, static_argnums=(2,))
def _first_episode_returns(policy, key, num_episodes):
    """Return of the first episode in each of ``num_episodes`` envs (float32 ``(N,)``)."""
    env, params = envs.make("Blackjack-v1")
    key_reset, key_run = jax.random.split(key)
    obs, state = jax.vmap(env.reset, in_axes=(0, None))(
        jax.random.split(key_reset, num_episodes), params
    )

    def step(carry, key):
        obs, state, active, total = carry
        key_act, key_step = jax.random.split(key)
        action = _policy_action(policy, key_act, obs)
        obs, state, reward, terminated, truncated, _ = jax.vmap(
            env.step, in_axes=(0, 0, 0, None)
        )(jax.random.split(key_step, num_episodes), state, action, params)
        total = total + jnp.where(active, reward, 0.0)
        return (obs, state, active & ~(terminated | truncated), total), None

    init = (obs, state, jnp.ones(num_episodes, bool), jnp.zeros(num_episodes))
    (_, _, active, total), _ = jax.lax.scan(step, init, jax.random.split(key_run, 22))
    return total, active


def _jax_mean_and_se(policy, seed, num_episodes=100_000):
    policy = jnp.asarray(policy, jnp.float32)
    returns, active = _first_episode_returns(policy, jax.random.key(seed), num_episodes)
    assert not bool(jnp.any(active)), "every episode ends within 21 steps"
    returns = np.asarray(returns, np.float64)
    return returns.mean(), returns.std() / np.sqrt(returns.size)


def _gymnasium_mean_and_se(policy, seed, num_episodes=15_000):
    env = gymnasium.make("Blackjack-v1")
    rng = np.random.default_rng(seed)
    returns = np.zeros(num_episodes)
    obs, _ = env.reset(seed=seed)
    for i in range(num_episodes):
        done = False
        while not done:
            action = int(rng.random() < policy[obs])
            obs, reward, terminated, truncated, _ = env.step(action)
            returns[i] += reward
            done = terminated or truncated
        obs, _ = env.reset()
    return returns.mean(), returns.std() / np.sqrt(num_episodes)


@pytest.mark.parametrize("name", list(FIXED_POLICIES))
def test_fixed_policy_returns_match_gymnasium_and_exact_value(name):
    policy, exact = FIXED_POLICIES[name]
    ours, ours_se = _jax_mean_and_se(policy, seed=1)
    theirs, theirs_se = _gymnasium_mean_and_se(policy, seed=2)
    assert abs(ours - theirs) < 3 * np.hypot(ours_se, theirs_se)
    assert abs(ours - exact) < 3 * ours_se
    assert abs(theirs - exact) < 3 * theirs_se


@pytest.mark.parametrize("name", list(FIXED_POLICIES))
def test_policy_value_reproduces_reference(name):
    policy, exact = FIXED_POLICIES[name]
    value = blackjack.policy_value(envs.make("Blackjack-v1")[1], policy)
    assert value == pytest.approx(exact, abs=1e-6)


@pytest.mark.parametrize("params", RULES)
def test_always_hitting_always_busts(params):
    assert blackjack.policy_value(params, np.ones(blackjack.POLICY_SHAPE)) == pytest.approx(-1.0)


@pytest.mark.parametrize("params", RULES)
def test_optimal_policy_is_consistent_and_beats_fixed_policies(params):
    value, policy = blackjack.optimal_policy_value(params)
    assert policy.shape == blackjack.POLICY_SHAPE and set(np.unique(policy)) <= {0, 1}
    assert blackjack.policy_value(params, policy) == pytest.approx(value, abs=1e-12)
    assert np.all(policy[21] == 0) and np.all(policy[:4] == 0)
    for hit_prob, _ in FIXED_POLICIES.values():
        assert value > blackjack.policy_value(params, hit_prob)
    # Any single change of the table is no better.
    rng = np.random.default_rng(0)
    for _ in range(20):
        flipped = policy.copy()
        s, d, u = rng.integers(12, 21), rng.integers(1, 11), rng.integers(0, 2)
        flipped[s, d, u] = 1 - flipped[s, d, u]
        assert blackjack.policy_value(params, flipped) <= value + 1e-12


def test_optimal_value_matches_monte_carlo_of_its_policy():
    params = envs.make("Blackjack-v1")[1]
    value, policy = blackjack.optimal_policy_value(params)
    assert -0.06 < value < -0.03
    mean, se = _jax_mean_and_se(policy.astype(float), seed=3)
    assert abs(mean - value) < 3 * se


def test_jit_vmap_thousands_of_envs_never_truncates():
    env, params = envs.make("Blackjack-v1")
    num_envs = 4096

    @jax.jit
    def run(key):
        key_reset, key_run = jax.random.split(key)
        keys = jax.random.split(key_reset, num_envs)
        obs, state = jax.vmap(env.reset, in_axes=(0, None))(keys, params)

        def step(state, key):
            key_act, key_step = jax.random.split(key)
            action = jax.random.randint(key_act, (num_envs,), 0, 2)
            obs, state, reward, terminated, truncated, info = jax.vmap(
                env.step, in_axes=(0, 0, 0, None)
            )(jax.random.split(key_step, num_envs), state, action, params)
            return state, (obs, reward, terminated, truncated, state.time)

        return obs, jax.lax.scan(step, state, jax.random.split(key_run, 30))[1]

    obs0, (obs, reward, terminated, truncated, time) = run(jax.random.key(0))
    space = env.observation_space(params)
    assert obs.shape == (30, num_envs, 3) and obs.dtype == jnp.float32
    assert bool(jnp.all(space.contains(obs))) and bool(jnp.all(space.contains(obs0)))
    assert set(np.unique(np.asarray(reward)).tolist()) <= {-1.0, 0.0, 1.0}
    assert not bool(jnp.any(truncated)) and int(jnp.max(time)) <= 21
    assert bool(jnp.all(jnp.where(terminated, time == 0, True)))  # auto-reset
