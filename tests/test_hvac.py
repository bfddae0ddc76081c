"""HVAC surrogates: physics invariants, Sinergym's reward, determinism, jit/vmap."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import hvac
from envs import hvac_weather as hw


def _quiet(b: hvac.BuildingParams) -> hvac.BuildingParams:
    """The building with every internal and solar gain switched off."""
    zero = jnp.zeros_like(b.base_gain)
    return b.replace(base_gain=zero, occupied_gain=zero, aperture_roof=zero,
                     aperture_facade=zero, perimeter_gain=jnp.float32(0.0),
                     perimeter_aperture=jnp.float32(0.0))


def test_network_solve_matches_numpy_on_the_building_systems():
    """The explicit 2 x 2 inverse (one zone) equals float64 LU on systems of the building's scale."""
    rng = np.random.default_rng(0)
    for _ in range(200):
        cap = 10.0 ** rng.uniform(5, 8, 2)
        ua = 10.0 ** rng.uniform(1, 3.5, 3)  # to outdoors, air-mass, mass-ground
        lap = np.array([[ua[0] + ua[1], -ua[1]], [-ua[1], ua[1] + ua[2]]])
        system = np.diag(cap) + hvac.DT_SECONDS * lap
        rhs = rng.normal(0, 1, (2, 2)) * np.array([[1e8], [1e3]])
        got = np.asarray(hvac.solve_network(jnp.asarray(system, jnp.float32), jnp.asarray(rhs, jnp.float32)))
        want = np.linalg.solve(system, rhs)
        np.testing.assert_allclose(got, want, rtol=2e-5, atol=1e-6 * np.abs(want).max())


def test_five_zone_solve_matches_numpy_on_random_networks():
    """Mass nodes eliminated, then Gauss-Jordan on the air nodes, equals float64 LU of the whole
    (10, 10) system, on random networks of the building's scale (every zone coupled to every
    other, stronger than the 5-zone building's ring and core), as accurately as float32 LU."""
    rng = np.random.default_rng(1)
    z = 5
    for _ in range(200):
        c_air, c_mass = 10.0 ** rng.uniform(5, 7, z), 10.0 ** rng.uniform(6, 8, z)
        to_out, air_mass, wall = (10.0 ** rng.uniform(1, 3.5, z) for _ in range(3))
        between = np.triu(10.0 ** rng.uniform(0, 3, (z, z)), 1)
        between = between + between.T
        l_aa = np.diag(to_out + air_mass + between.sum(1)) - between
        coupling = -hvac.DT_SECONDS * air_mass
        mass_diag = c_mass + hvac.DT_SECONDS * (wall + air_mass)
        air_system = np.diag(c_air) + hvac.DT_SECONDS * l_aa
        full = np.block([[air_system, np.diag(coupling)], [np.diag(coupling), np.diag(mass_diag)]])
        rhs = rng.normal(0, 1, (2 * z, 1 + z)) * 10.0 ** rng.uniform(3, 8, (1, 1 + z))
        got = np.asarray(hvac.solve_zones(*(jnp.asarray(a, jnp.float32) for a in (air_system, coupling, mass_diag, rhs))))
        want = np.linalg.solve(full, rhs)
        # normwise per column, as float32 LU of the whole system reaches (3e-7 of the column's max here)
        err = np.abs(got - want) / np.abs(want).max(0)
        assert err.max() < 2e-6, err.max()


@pytest.mark.parametrize("num_zones", [1, 5])
def test_energy_balance_without_gains(num_zones):
    """No heat from nothing: stored heat changes by exactly the heat exchanged with outdoors,
    and with the HVAC off every node relaxes towards the outdoor temperature without overshoot."""
    b = _quiet(hvac.building_1zone() if num_zones == 1 else hvac.building_5zone())
    z = num_zones
    temps = jnp.asarray(np.random.default_rng(0).uniform(14, 28, 2 * z), jnp.float32)
    t_out = jnp.float32(21.0)
    zero = jnp.zeros(z)
    cap = np.concatenate([b.c_air, b.c_mass]).astype(np.float64)
    lo, hi = min(temps.min(), t_out), max(temps.max(), t_out)
    dev = np.abs(np.asarray(temps) - 21.0).max()
    for _ in range(200):
        new, q = hvac.thermal_step(temps, t_out, zero, zero, jnp.float32(1.0),
                                   jnp.float32(-100.0), jnp.float32(100.0), b)
        assert np.all(np.asarray(q) == 0.0)
        g = np.concatenate([b.ua_window + b.ua_vent, b.ua_wall])
        stored = np.sum(cap * (np.asarray(new, np.float64) - np.asarray(temps, np.float64)))
        exchanged = hvac.DT_SECONDS * np.sum(g * (21.0 - np.asarray(new, np.float64)))
        assert stored == pytest.approx(exchanged, rel=2e-3, abs=2e3)
        assert np.all(np.asarray(new) >= lo - 1e-3) and np.all(np.asarray(new) <= hi + 1e-3)
        new_dev = np.abs(np.asarray(new) - 21.0).max()
        assert new_dev <= dev + 1e-4
        temps, dev = new, new_dev
    assert dev < 1.0


@pytest.mark.parametrize("num_zones", [1, 5])
def test_setpoint_tracking_within_capacity(num_zones):
    b = _quiet(hvac.building_1zone() if num_zones == 1 else hvac.building_5zone())
    z = num_zones
    zero = jnp.zeros(z)
    big = b.replace(heat_capacity=jnp.full(z, 1e6), cool_capacity=jnp.full(z, 1e6))
    cold = jnp.full(2 * z, 10.0)
    new, q = hvac.thermal_step(cold, jnp.float32(0.0), zero, zero, jnp.float32(0.0),
                               jnp.float32(20.0), jnp.float32(24.0), big)
    np.testing.assert_allclose(new[:z], 20.0, atol=0.05)
    assert np.all(np.asarray(q) > 0)
    hot = jnp.full(2 * z, 32.0)
    new, q = hvac.thermal_step(hot, jnp.float32(40.0), zero, zero, jnp.float32(0.0),
                               jnp.float32(20.0), jnp.float32(24.0), big)
    np.testing.assert_allclose(new[:z], 24.0, atol=0.05)
    assert np.all(np.asarray(q) < 0)
    # inside the deadband the HVAC stays off
    mid = jnp.full(2 * z, 22.0)
    new, q = hvac.thermal_step(mid, jnp.float32(22.0), zero, zero, jnp.float32(0.0),
                               jnp.float32(20.0), jnp.float32(24.0), big)
    np.testing.assert_allclose(q, 0.0)
    # beyond capacity: full power, temperature short of the setpoint
    small = b.replace(heat_capacity=jnp.full(z, 100.0))
    new, q = hvac.thermal_step(cold, jnp.float32(-10.0), zero, zero, jnp.float32(0.0),
                               jnp.float32(20.0), jnp.float32(24.0), small)
    np.testing.assert_allclose(q, 100.0, rtol=1e-6)
    assert np.all(np.asarray(new[:z]) < 20.0)


def _rollout(env, params, key, actions):
    def body(state, inp):
        k, a = inp
        obs, state, reward, term, trunc, info = env.step(k, state, a, params)
        return state, (obs, reward, term, trunc, info)

    k0, k1 = jax.random.split(key)
    obs0, state = env.reset(k0, params)
    keys = jax.random.split(k1, actions.shape[0])
    return obs0, jax.lax.scan(body, state, (keys, actions))[1]


@pytest.mark.parametrize("env_id", ["HVAC-1Zone-v0", "HVAC-5Zone-v0"])
def test_reward_terms_match_numpy(env_id):
    env, params = envs.make(env_id)
    spec = envs.spec(env_id)
    params = hvac.make_params(env.num_zones, start_day=140, num_days=40)  # spans 1 June
    actions = jax.random.randint(jax.random.key(3), (40 * 96,), 0, 10)
    _, (_, reward, _, _, info) = jax.jit(lambda k, a: _rollout(env, params, k, a))(
        jax.random.key(1), actions)
    obs = info["final_observation"]  # the last step auto-resets: compare pre-reset values
    obs, reward = np.asarray(obs, np.float64), np.asarray(reward, np.float64)
    names = spec.feature_names
    month, day = obs[:, names.index("month")], obs[:, names.index("day_of_month")]
    summer = ((month > 6) | ((month == 6) & (day >= 1))) & (month < 10)
    temps = obs[:, [i for i, n in enumerate(names) if n.endswith("air_temperature")]]
    low = np.where(summer, 23.0, 20.0)[:, None]
    high = np.where(summer, 26.0, 23.5)[:, None]
    violation = (np.maximum(low - temps, 0) + np.maximum(temps - high, 0)).sum(1)
    power = obs[:, names.index("HVAC_electricity_demand_rate")]
    energy_term = -0.5 * 1e-4 * power
    comfort_term = -0.5 * violation
    assert summer.any() and (~summer).any()
    np.testing.assert_allclose(info["energy_term"], energy_term, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(info["comfort_term"], comfort_term, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(reward, energy_term + comfort_term, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(obs[:, names.index("total_electricity_HVAC")], power * 900,
                               rtol=1e-5)
    np.testing.assert_allclose(obs[:, names.index("heating_setpoint")],
                               np.asarray(hvac.HEATING_SETPOINTS)[np.asarray(actions)])


def test_determinism_and_seeds():
    env, params = envs.make("HVAC-1Zone-v0")
    params = hvac.make_params(1, num_days=3)
    run = jax.jit(lambda k, a: _rollout(env, params, k, a))
    actions = jnp.full((3 * 96,), 8)
    a = run(jax.random.key(7), actions)
    b = run(jax.random.key(7), actions)
    c = run(jax.random.key(8), actions)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(x, y)
    assert not np.allclose(a[1][0][:, 3], c[1][0][:, 3])  # outdoor temperature noise differs
    # truncation after num_days, with auto-reset
    trunc = np.asarray(a[1][3])
    assert trunc[-1] and not trunc[:-1].any()


def test_jit_vmap_256_envs():
    env, params = envs.make("HVAC-5Zone-v0")
    n = 256
    keys = jax.random.split(jax.random.key(0), n)
    obs, state = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
    assert obs.shape == (n, 29)

    @jax.jit
    def run(state, key):
        def body(state, k):
            ka, ks = jax.random.split(k)
            actions = jax.random.randint(ka, (n,), 0, 10)
            obs, state, r, _, _, _ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                jax.random.split(ks, n), state, actions, params)
            return state, (obs, r)
        return jax.lax.scan(body, state, jax.random.split(key, 96))

    state, (obs, r) = run(state, jax.random.key(1))
    assert obs.shape == (96, n, 29) and r.shape == (96, n)
    assert np.isfinite(np.asarray(obs)).all() and np.isfinite(np.asarray(r)).all()
    assert np.asarray(r).max() <= 0.0
    assert np.unique(np.asarray(obs[-1, :, 3])).size > 1  # per-env weather noise


def test_weather_and_calendar():
    p = hw.CLIMATES["hot"]
    hours = jnp.arange(0, 8760, 0.25)
    w = jax.vmap(lambda h: hw.weather_at(h, 0.0, 0.0, p))(hours)
    assert float(w.temperature.mean()) == pytest.approx(p.temp_mean, abs=0.3)
    night = (w.sin_elevation <= 0)
    assert float(w.direct[night].max()) == 0.0 and float(w.diffuse[night].max()) == 0.0
    assert float(w.direct.max()) > 500
    doy, month, day, hour = jax.vmap(hw.calendar)(jnp.array([0.0, 31 * 24.0 + 5.5, 8759.9]))
    np.testing.assert_array_equal(month, [1, 2, 12])
    np.testing.assert_array_equal(day, [1, 1, 31])
    np.testing.assert_array_equal(hour, [0, 5, 23])
    np.testing.assert_array_equal(doy, [1, 32, 365])
    hot, cool = (jax.vmap(lambda h, c=c: hw.weather_at(h, 0.0, 0.0, hw.CLIMATES[c]))(hours)
                 for c in ("hot", "cool"))
    assert float(hot.temperature.mean()) > float(cool.temperature.mean()) + 5


def test_spec_and_params_validation():
    spec = envs.spec("HVAC-1Zone-v0")
    assert spec.obs_dim == 17 and spec.num_actions == 10
    assert spec.action_names[8] == "heat20_cool23.25"
    assert spec.feature_names[9] == "air_temperature"
    spec5 = envs.spec("HVAC-5Zone-v0")
    assert spec5.obs_dim == 29 and "space5_1_air_temperature" in spec5.feature_names
    with pytest.raises(ValueError, match="climate"):
        hvac.make_params(1, climate="arctic")
    with pytest.raises(ValueError, match="start_day"):
        hvac.make_params(1, start_day=0)
