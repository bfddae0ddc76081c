"""Calibrate ``HVAC-1Zone-v0``'s building to recorded EnergyPlus traces (optax on the JAX model).

``python -m envs.hvac_calibrate`` reads ``envs/data/sinergym_5zone_hot.npz`` (recorded by
``envs/data/record_sinergym.py``: a year of real ``Eplus-5zone-hot-discrete-v1`` under uniformly
random actions, and the yearly returns of the ten constant actions) and writes
``envs/data/hvac_1zone_calibrated.json``: the fitted :class:`envs.hvac.BuildingParams` and the
errors on held-out weeks (every fourth week).

The model is driven by the recorded weather, occupancy and actions. The air temperature is
teacher-forced (each step starts from the measured zone temperature, the unobserved mass node
follows the model): that gives the one-step prediction. From each midnight of a held-out week
the model then runs free for 24 hours (the 24-hour-ahead error). The loss combines one-step and
free-running zone-temperature errors with the HVAC electric power error.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from envs import hvac
from envs import hvac_weather as hw

TRACE = Path(__file__).with_name("data") / "sinergym_5zone_hot.npz"
HORIZON = hvac.STEPS_PER_DAY
# BuildingParams fields fitted in log space (positive) or logit space (fractions)
LOG_FIELDS = ("c_air", "c_mass", "ua_window", "ua_wall", "ua_air_mass", "ua_vent",
              "aperture_roof", "base_gain", "occupied_gain", "heat_capacity", "cool_capacity",
              "fan_base", "fan_occupied", "load_fan_ratio", "heat_elec_ratio",
              "cool_elec_ratio", "cool_elec_slope", "perimeter_ua", "perimeter_aperture",
              "perimeter_gain")
LOGIT_FIELDS = ("solar_to_mass", "internal_to_mass")


def load_trace(path: Path = TRACE) -> dict[str, jax.Array]:
    """Model inputs and targets of the random-action year, each (T,) float32.

    Keys: ``t_out``, ``direct``, ``diffuse``, ``hours`` (end of each step), ``occupancy``
    (fraction of SPACE5-1's 20 occupants), ``heating_sp``, ``cooling_sp``, ``t_air``,
    ``power``, ``t_air0`` () (temperature at reset).
    """
    data = np.load(path)
    names = [str(v) for v in data["variables"]]
    obs = data["random_obs"]
    col = lambda n: jnp.asarray(obs[:, names.index(n)], jnp.float32)  # noqa: E731
    actions = data["random_actions"].astype(int)
    steps = obs.shape[0]
    return {
        "t_out": col("outdoor_temperature"), "direct": col("direct_solar_radiation"),
        "diffuse": col("diffuse_solar_radiation"),
        "hours": jnp.arange(1, steps + 1, dtype=jnp.float32) * hvac.DT_HOURS,
        "occupancy": col("people_occupant") / 20.0,
        "heating_sp": jnp.asarray(hvac.HEATING_SETPOINTS, jnp.float32)[actions],
        "cooling_sp": jnp.asarray(hvac.COOLING_SETPOINTS, jnp.float32)[actions],
        "t_air": col("air_temperature"), "power": col("HVAC_electricity_demand_rate"),
        "t_air0": jnp.float32(data["random_obs0"][names.index("air_temperature")]),
    }


def transition(b: hvac.BuildingParams, temps: jax.Array, x: dict[str, jax.Array],
               latitude: float) -> tuple[jax.Array, jax.Array]:
    """One model step from node temperatures ``temps`` (2,) under inputs ``x`` (scalars).

    Returns ``(temps' (2,), HVAC electric power ())``.
    """
    sin_el, azimuth = sun_position(x["hours"], latitude)
    weather = hw.Weather(x["t_out"], jnp.float32(0.0), jnp.float32(0.0), jnp.float32(0.0),
                         x["diffuse"], x["direct"], sin_el, azimuth)
    solar, solar_perimeter = hvac.solar_gains(weather, b)
    internal = b.base_gain + b.occupied_gain * x["occupancy"]
    q_air = (1 - b.solar_to_mass) * solar + (1 - b.internal_to_mass) * internal
    q_mass = b.solar_to_mass * solar + b.internal_to_mass * internal
    new, q = hvac.thermal_step(temps, x["t_out"], q_air, q_mass, x["occupancy"],
                               x["heating_sp"], x["cooling_sp"], b)
    perimeter = hvac.perimeter_loads(x["t_out"], solar_perimeter, x["occupancy"],
                                     x["heating_sp"], x["cooling_sp"], b)
    return new, hvac.hvac_power(q, perimeter, x["t_out"], x["occupancy"], b)


def sun_position(hours: jax.Array, latitude: float) -> tuple[jax.Array, jax.Array]:
    """``(sin elevation, azimuth)`` at ``hours`` (the geometry of :func:`hw.weather_at`)."""
    w = hw.weather_at(hours, jnp.float32(0.0), jnp.float32(0.0),
                      hw.CLIMATES["hot"].replace(latitude=latitude))
    return w.sin_elevation, w.azimuth


def teacher_forced(b: hvac.BuildingParams, trace: dict[str, jax.Array],
                   latitude: float) -> tuple[jax.Array, jax.Array, jax.Array]:
    """One-step predictions along the trace.

    Returns ``(t_air_pred (T,), power_pred (T,), temps_before (T, 2))`` where
    ``temps_before[t]`` are the (measured air, filtered mass) temperatures step t starts from.
    """
    inputs = {k: v for k, v in trace.items() if k not in ("t_air", "t_air0", "power")}
    measured_before = jnp.concatenate([trace["t_air0"][None], trace["t_air"][:-1]])

    def body(mass, xs):
        x, t_air = xs
        temps = jnp.stack([t_air, mass])
        new, power = transition(b, temps, x, latitude)
        return new[1], (new[0], power, temps)

    _, (pred, power, before) = jax.lax.scan(body, trace["t_air0"], (inputs, measured_before))
    return pred, power, before


def free_run(b: hvac.BuildingParams, trace: dict[str, jax.Array], starts: jax.Array,
             temps0: jax.Array, latitude: float) -> jax.Array:
    """Free-running air temperature (W, HORIZON) from ``temps0`` (W, 2) at step ``starts`` (W,)."""
    inputs = {k: v for k, v in trace.items() if k not in ("t_air", "t_air0", "power")}

    def one(start, temps):
        window = jax.tree.map(lambda v: jax.lax.dynamic_slice_in_dim(v, start, HORIZON), inputs)

        def body(temps, x):
            new, _ = transition(b, temps, x, latitude)
            return new, new[0]

        return jax.lax.scan(body, temps, window)[1]

    return jax.vmap(one)(starts, temps0)


def pack(b: hvac.BuildingParams) -> dict[str, jax.Array]:
    """Unconstrained parameters of ``b`` (log / logit of the fitted fields)."""
    theta = {k: jnp.log(getattr(b, k)) for k in LOG_FIELDS}
    theta.update({k: jnp.log(getattr(b, k) / (1 - getattr(b, k))) for k in LOGIT_FIELDS})
    return theta


def unpack(theta: dict[str, jax.Array], base: hvac.BuildingParams) -> hvac.BuildingParams:
    """Inverse of :func:`pack`, other fields from ``base``."""
    fields = {k: jnp.exp(theta[k]) for k in LOG_FIELDS}
    fields.update({k: jax.nn.sigmoid(theta[k]) for k in LOGIT_FIELDS})
    return base.replace(**fields)


def split_weeks(num_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Boolean masks (T,) of training steps and held-out steps (every fourth week)."""
    week = np.arange(num_steps) // (7 * hvac.STEPS_PER_DAY)
    held = week % 4 == 3
    return ~held, held


def errors(b: hvac.BuildingParams, trace: dict[str, jax.Array], mask: np.ndarray,
           latitude: float) -> dict[str, float]:
    """One-step and 24-hour-ahead zone-temperature RMSE (degC) and power RMSE (W) on ``mask``."""
    pred, power, before = teacher_forced(b, trace, latitude)
    m = jnp.asarray(mask)
    rmse = lambda e, w: float(jnp.sqrt(jnp.sum(jnp.where(w, e ** 2, 0)) / jnp.sum(w)))  # noqa
    starts = np.arange(0, len(mask) - HORIZON, hvac.STEPS_PER_DAY)
    starts = starts[mask[starts] & mask[starts + HORIZON - 1]]
    runs = free_run(b, trace, jnp.asarray(starts), before[starts], latitude)
    truth = jnp.stack([trace["t_air"][s:s + HORIZON] for s in starts])
    return {"one_step_rmse": rmse(pred - trace["t_air"], m),
            "day_ahead_rmse": float(jnp.sqrt(jnp.mean((runs[:, -1] - truth[:, -1]) ** 2))),
            "day_window_rmse": float(jnp.sqrt(jnp.mean((runs - truth) ** 2))),
            "power_rmse": rmse(power - trace["power"], m),
            "power_mean_real": float(jnp.mean(trace["power"][m])),
            "power_mean_model": float(jnp.mean(power[m]))}


def fit(trace: dict[str, jax.Array], train: np.ndarray, steps: int = 400,
        learning_rate: float = 0.03, latitude: float = 32.1,
        start: hvac.BuildingParams | None = None) -> tuple[hvac.BuildingParams, list[float]]:
    """Adam on the packed parameters; returns the fitted building and the loss curve."""
    base = hvac.default_building_1zone() if start is None else start
    base = base.replace(occupancy=jnp.asarray(hvac.SINERGYM_OCCUPANCY))
    m = jnp.asarray(train, jnp.float32)
    starts = np.arange(0, len(train) - HORIZON, hvac.STEPS_PER_DAY)
    starts = jnp.asarray(starts[train[starts] & train[starts + HORIZON - 1]])

    def loss_fn(theta):
        b = unpack(theta, base)
        pred, power, before = teacher_forced(b, trace, latitude)
        one = jnp.sum(m * (pred - trace["t_air"]) ** 2) / jnp.sum(m)
        p_err = jnp.sum(m * ((power - trace["power"]) / 1000.0) ** 2) / jnp.sum(m)
        runs = free_run(b, trace, starts, jax.lax.stop_gradient(before[starts]), latitude)
        truth = jax.vmap(lambda s: jax.lax.dynamic_slice_in_dim(trace["t_air"], s, HORIZON))(
            starts)
        multi = jnp.mean((runs - truth) ** 2)
        return 10.0 * one + multi + 0.5 * p_err

    opt = optax.adam(learning_rate)
    theta = pack(base)
    state = opt.init(theta)

    @jax.jit
    def update(theta, state):
        loss, grad = jax.value_and_grad(loss_fn)(theta)
        updates, state = opt.update(grad, state)
        return optax.apply_updates(theta, updates), state, loss

    curve = []
    for _ in range(steps):
        theta, state, loss = update(theta, state)
        curve.append(float(loss))
    return unpack(theta, base), curve


def replay_returns(b: hvac.BuildingParams, trace: dict[str, jax.Array],
                   latitude: float) -> np.ndarray:
    """Yearly return (10,) of each constant action, model driven by the recorded weather."""
    inputs = {k: v for k, v in trace.items() if k not in ("t_air", "t_air0", "power")}
    doy = jax.vmap(lambda h: hw.calendar(h)[0])(trace["hours"])
    params = hvac.make_params(1, building=b)
    heating = jnp.asarray(hvac.HEATING_SETPOINTS)
    cooling = jnp.asarray(hvac.COOLING_SETPOINTS)

    def one(action):
        x_all = {**inputs,
                 "heating_sp": jnp.full_like(trace["t_out"], heating[action]),
                 "cooling_sp": jnp.full_like(trace["t_out"], cooling[action])}

        def body(temps, xs):
            x, d = xs
            new, power = transition(b, temps, x, latitude)
            r, _, _ = hvac.linear_reward(power, hvac.comfort_violation(new[:1], d), params)
            return new, r

        temps0 = jnp.full(2, trace["t_air0"])
        return jnp.sum(jax.lax.scan(body, temps0, (x_all, doy))[1])

    return np.asarray(jax.jit(jax.vmap(one))(jnp.arange(10)))


def real_returns(path: Path = TRACE) -> np.ndarray:
    """Real Sinergym's yearly return (10,) of each constant action, from the recording."""
    data = np.load(path)
    return np.array([float(data[f"const{k}_rewards"].sum()) for k in range(10)])


def main() -> None:
    trace = load_trace()
    train, held = split_weeks(trace["t_out"].shape[0])
    start = time.perf_counter()
    building, curve = fit(trace, train)
    seconds = time.perf_counter() - start
    report = {"held_out": errors(building, trace, held, 32.1),
              "train": errors(building, trace, train, 32.1),
              "uncalibrated_held_out": errors(
                  hvac.default_building_1zone(), trace, held, 32.1),
              "fit_seconds": seconds, "loss_first": curve[0], "loss_last": curve[-1]}
    report["returns_real"] = real_returns().tolist()
    report["returns_replay"] = replay_returns(building, trace, 32.1).tolist()
    hvac.CALIBRATED_1ZONE.write_text(json.dumps(
        {"source": "envs/data/sinergym_5zone_hot.npz (Eplus-5zone-hot-discrete-v1)",
         "report": report, "building": hvac.building_to_json(building)}, indent=1))
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
