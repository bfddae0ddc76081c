"""HVAC surrogates ``HVAC-1Zone-v0`` and ``HVAC-5Zone-v0``: jittable building-thermal envs.

Modelled on Sinergym's 5Zone office (463.6 m2, one storey, VAV with DX cooling and electric
heating) with Sinergym's observation, action and reward design:

* 15-minute steps; an episode is a year (35,040 steps) by default; :func:`make_params` sets the
  start day, length and climate (``hot``, ``mixed``, ``cool``; see :mod:`envs.hvac_weather`).
* thermal model: per zone an air node and a mass node (RC network), zones exchange heat with
  their neighbours, integrated with backward Euler (unconditionally stable, exact discrete
  energy balance) at the 15-minute step; an ideal thermostat between the heating and cooling
  setpoints with limited capacity; HVAC electric power from the delivered heat and fan power.
  The 1-zone surrogate models Sinergym's observed zone SPACE5-1 (the core) and adds a
  quasi-steady load of the unmodelled perimeter zones to the building's electric power.
* observation (float32): Sinergym's 17 variables in its order and units; the 5-zone version has
  ``<zone>_air_temperature``, ``<zone>_air_humidity``, ``<zone>_people_occupant`` per zone
  (29 variables). ``co2_emission`` is 0 as in Sinergym's 5Zone model (no emission factors).
* actions: Discrete(10), Sinergym's (heating, cooling) setpoint pairs.
* reward: Sinergym's ``LinearReward``; ``info`` carries ``energy_term``, ``comfort_term``,
  ``total_power_demand`` and ``total_temperature_violation``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from gymnax.environments import environment, spaces

from envs import hvac_weather as hw

DT_SECONDS = 900.0
DT_HOURS = DT_SECONDS / 3600.0
STEPS_PER_DAY = 96
HEATING_SETPOINTS = (12.0, 13.0, 14.0, 15.0, 16.0, 17.0, 18.0, 19.0, 20.0, 21.0)
COOLING_SETPOINTS = (30.0, 29.0, 28.0, 27.0, 26.0, 25.0, 24.0, 23.25, 23.25, 23.25)
ACTION_NAMES = tuple(f"heat{h:g}_cool{c:g}" for h, c in zip(HEATING_SETPOINTS, COOLING_SETPOINTS))
ZONES_5 = ("space1_1", "space2_1", "space3_1", "space4_1", "space5_1")  # S, E, N, W, core
WEATHER_VARIABLES = ("outdoor_temperature", "outdoor_humidity", "wind_speed", "wind_direction",
                     "diffuse_solar_radiation", "direct_solar_radiation")
ZONE_VARIABLES = ("air_temperature", "air_humidity", "people_occupant")
TAIL_VARIABLES = ("heating_setpoint", "cooling_setpoint", "co2_emission",
                  "HVAC_electricity_demand_rate", "total_electricity_HVAC")
SUMMER_DAYS = (152, 273)  # 1 June .. 30 September (day of year, non-leap)
CALIBRATED_1ZONE = Path(__file__).with_name("data") / "hvac_1zone_calibrated.json"


RBC_SUMMER_ACTION = 4  # heat 16, cool 26: cool to the summer comfort limit
RBC_WINTER_ACTION = 8  # heat 20, cool 23.25: heat to the winter comfort limit


def rule_based_controller(obs: jax.Array, feature_names: tuple[str, ...]) -> jax.Array:
    """Sinergym-default-like rule-based controller (RBC): comfort-range setpoints by season.

    1 June to 30 September (``month`` 6..9): action 4 (heat 16, cool 26); otherwise action 8
    (heat 20, cool 23.25). ``obs [..., D]`` with names ``feature_names`` (any env with a ``month``
    feature, e.g. both surrogates and ``sinergym:Eplus-5zone-hot-discrete-v1``) -> int32 ``[...]``.
    """
    month = obs[..., feature_names.index("month")]
    return jnp.where((month >= 6) & (month <= 9), RBC_SUMMER_ACTION, RBC_WINTER_ACTION).astype(jnp.int32)


def feature_names(num_zones: int) -> tuple[str, ...]:
    """Observation names: Sinergym's 17 for one zone, per-zone names for five."""
    if num_zones == 1:
        zone = ZONE_VARIABLES
    else:
        zone = tuple(f"{z}_{v}" for v in ZONE_VARIABLES for z in ZONES_5[:num_zones])
    return ("month", "day_of_month", "hour", *WEATHER_VARIABLES, *zone, *TAIL_VARIABLES)


@struct.dataclass
class BuildingParams:
    """Physical parameters; arrays are per zone, shape (Z,), unless noted. SI units (W, J, K)."""

    floor_area: jax.Array
    c_air: jax.Array            # J/K heat capacity of the air node (air + furnishings)
    c_mass: jax.Array           # J/K of the mass node (floor, walls, roof)
    ua_window: jax.Array        # W/K air <-> outdoor (windows, infiltration)
    ua_wall: jax.Array          # W/K mass <-> outdoor (opaque envelope)
    ua_air_mass: jax.Array      # W/K air <-> mass (surface convection)
    ua_vent: jax.Array          # W/K outdoor air at full occupancy (scaled by occupancy)
    ua_zone: jax.Array          # (Z, Z) W/K between zones, symmetric, zero diagonal
    aperture_roof: jax.Array    # m2 effective for global horizontal irradiance
    aperture_facade: jax.Array  # m2 effective for irradiance on the zone's vertical facade
    facade_azimuth: jax.Array   # radians from south, positive west
    base_gain: jax.Array        # W internal gain at all times
    occupied_gain: jax.Array    # W extra internal gain at full occupancy (people, lights)
    people_peak: jax.Array      # occupants at full occupancy
    heat_capacity: jax.Array    # W
    cool_capacity: jax.Array    # W
    solar_to_mass: jax.Array    # () fraction of solar gain absorbed by the mass node
    internal_to_mass: jax.Array  # () fraction of internal gain absorbed by the mass node
    latent_per_person: jax.Array  # () kg/kg humidity ratio increase per occupant per m2
    fan_base: jax.Array         # () W electric at all times
    fan_occupied: jax.Array     # () W electric at full occupancy
    load_fan_ratio: jax.Array   # () W electric per W of thermal load (fans, pumps)
    heat_elec_ratio: jax.Array  # () W electric per W heat delivered (1 / COP)
    cool_elec_ratio: jax.Array  # () W electric per W heat removed at 25 degC outdoor
    cool_elec_slope: jax.Array  # () relative increase of cool_elec_ratio per degC outdoor
    perimeter_ua: jax.Array     # () W/K of unmodelled zones (1-zone surrogate; 0 for 5 zones)
    perimeter_aperture: jax.Array  # () m2 solar aperture of the unmodelled zones
    perimeter_gain: jax.Array   # () W internal gain of the unmodelled zones at full occupancy
    initial_temperature: jax.Array  # () degC of every node at reset
    occupancy: jax.Array        # (3, 24) occupancy fraction: weekday, Saturday, Sunday


@struct.dataclass
class EnvParams:
    """Episode, weather, building and reward parameters (a pytree; vmappable)."""

    weather: hw.WeatherParams
    building: BuildingParams
    max_steps_in_episode: int = 35040
    start_day: int = 1            # day of year at reset (1 = 1 January)
    reward_weight: float = 0.5    # W in LinearReward
    lambda_energy: float = 1e-4   # per W
    lambda_temperature: float = 1.0  # per degC


@struct.dataclass
class EnvState(environment.EnvState):
    """``time`` steps since reset; ``temps`` (2Z,) air then mass node temperatures in degC."""

    time: int
    temps: jax.Array
    temp_noise: jax.Array
    cloud_noise: jax.Array
    heating_setpoint: jax.Array
    cooling_setpoint: jax.Array
    power: jax.Array       # W electric over the last step
    q_hvac: jax.Array      # (Z,) W delivered by the HVAC over the last step (heating > 0)


# Weekday occupancy of Sinergym's SPACE5-1 (fraction of its 20 occupants) by hour; no one at
# weekends. Measured from the recorded EnergyPlus trace.
_WEEKDAY = (0, 0, 0, 0, 0, 0, 0, 0.25, 1, 1, 0.95, 0.7, 0.5, 0.85, 1, 1, 1, 0.875, 0.4, 0.1,
            0.075, 0, 0, 0)
SINERGYM_OCCUPANCY = np.array([_WEEKDAY, [0.0] * 24, [0.0] * 24], np.float32)


def default_building_1zone() -> BuildingParams:
    """Uncalibrated physical guess for SPACE5-1 (182.5 m2 core zone); calibration starts here."""
    f = lambda x: jnp.asarray([x], jnp.float32)  # noqa: E731
    s = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    return BuildingParams(
        floor_area=f(182.5), c_air=f(3.0e6), c_mass=f(2.5e7), ua_window=f(20.0),
        ua_wall=f(60.0), ua_air_mass=f(1500.0), ua_vent=f(150.0), ua_zone=jnp.zeros((1, 1)),
        aperture_roof=f(1.0), aperture_facade=f(0.0), facade_azimuth=f(0.0),
        base_gain=f(300.0), occupied_gain=f(3000.0), people_peak=f(20.0),
        heat_capacity=f(12000.0), cool_capacity=f(15000.0), solar_to_mass=s(0.6),
        internal_to_mass=s(0.4), latent_per_person=s(2e-6), fan_base=s(120.0),
        fan_occupied=s(1000.0), load_fan_ratio=s(0.05), heat_elec_ratio=s(1.0),
        cool_elec_ratio=s(0.33), cool_elec_slope=s(0.02), perimeter_ua=s(300.0),
        perimeter_aperture=s(10.0), perimeter_gain=s(3000.0), initial_temperature=s(20.0),
        occupancy=jnp.asarray(SINERGYM_OCCUPANCY),
    )


def building_to_json(b: BuildingParams) -> dict[str, Any]:
    """Plain-JSON form of ``b`` (nested lists)."""
    return {k: np.asarray(v).tolist() for k, v in vars(b).items()}


def building_from_json(d: dict[str, Any]) -> BuildingParams:
    """Inverse of :func:`building_to_json`."""
    return BuildingParams(**{k: jnp.asarray(v, jnp.float32) for k, v in d.items()})


def building_1zone() -> BuildingParams:
    """The calibrated 1-zone building (``envs/data/hvac_1zone_calibrated.json``) if present."""
    if CALIBRATED_1ZONE.exists():
        return building_from_json(json.loads(CALIBRATED_1ZONE.read_text())["building"])
    return default_building_1zone()


def building_5zone() -> BuildingParams:
    """Five zones (S, E, N, W perimeter and core), scaled per floor area from the 1-zone core.

    The core keeps the 1-zone thermal parameters; perimeter zones add 30 % glazing
    (U = 3 W/m2K) and opaque wall (U = 0.5 W/m2K) on their 2.4 m high facade. Each perimeter
    zone touches its two perimeter neighbours (5.2 m corner partitions) and the core
    (partition as long as its facade minus the corners), interior partitions 2 W/m2K.
    """
    core = building_1zone()
    area = jnp.array([99.16, 42.73, 96.48, 42.73, 182.49], jnp.float32)
    rel = area / core.floor_area[0]
    facade = jnp.array([30.5, 15.2, 30.5, 15.2, 0.0], jnp.float32)  # m of exterior wall
    perim = (facade > 0).astype(jnp.float32)
    length = np.zeros((5, 5), np.float32)
    for i in range(4):
        length[i, (i + 1) % 4] = length[(i + 1) % 4, i] = 5.2
        length[i, 4] = length[4, i] = float(facade[i]) - 7.4
    height = 2.4
    return core.replace(
        floor_area=area, c_air=core.c_air * rel, c_mass=core.c_mass * rel,
        ua_window=core.ua_window * rel + facade * height * 0.3 * 3.0,
        ua_wall=core.ua_wall * rel + facade * height * 0.7 * 0.5,
        ua_air_mass=core.ua_air_mass * rel, ua_vent=core.ua_vent * rel,
        ua_zone=jnp.asarray(length * height * 2.0),
        aperture_roof=core.aperture_roof * rel,
        aperture_facade=facade * height * 0.3 * 0.5,  # glazing area x solar heat gain coefficient
        facade_azimuth=jnp.array([0.0, -jnp.pi / 2, jnp.pi, jnp.pi / 2, 0.0], jnp.float32),
        base_gain=core.base_gain * rel, occupied_gain=core.occupied_gain * rel,
        people_peak=jnp.round(core.people_peak * rel),
        heat_capacity=core.heat_capacity * rel * (1.0 + perim),
        cool_capacity=core.cool_capacity * rel * (1.0 + perim),
        perimeter_ua=jnp.float32(0.0), perimeter_aperture=jnp.float32(0.0),
        perimeter_gain=jnp.float32(0.0),
    )


def solar_gains(weather: hw.Weather, b: BuildingParams) -> tuple[jax.Array, jax.Array]:
    """Solar heat gains ``(zones (Z,), unmodelled perimeter ())`` in W.

    Roof apertures take the global horizontal irradiance, facade apertures the direct beam on
    their vertical facade plus half the diffuse sky.
    """
    up = weather.sin_elevation > 0
    ghi = weather.direct * jnp.maximum(weather.sin_elevation, 0.0) + weather.diffuse
    cos_el = jnp.sqrt(jnp.clip(1.0 - weather.sin_elevation ** 2, 0.0, 1.0))
    incidence = cos_el * jnp.cos(weather.azimuth - b.facade_azimuth)
    facade = weather.direct * jnp.maximum(incidence, 0.0) * up + 0.5 * weather.diffuse
    return b.aperture_roof * ghi + b.aperture_facade * facade, b.perimeter_aperture * ghi


def solve_network(system: jax.Array, rhs: jax.Array) -> jax.Array:
    """``system^-1 rhs`` for the one-zone (2, 2) network system and (2, m) right-hand sides: the
    explicit 2 x 2 inverse (the system is diagonally dominant, so its determinant has no
    cancellation), about 2x the speed of the batched LU under vmap."""
    (a, b), (c, d) = system[0], system[1]
    return jnp.stack([d * rhs[0] - b * rhs[1], a * rhs[1] - c * rhs[0]]) / (a * d - b * c)


def gauss_jordan(system: jax.Array, rhs: jax.Array) -> jax.Array:
    """``system^-1 rhs`` for a strictly diagonally dominant (Z, Z) system and (Z, m) right-hand
    sides, by Gauss-Jordan elimination without pivoting (dominance makes every pivot positive
    and the elimination stable), unrolled over the Z pivots: elementwise work XLA vectorises
    across vmapped envs, where a batched LU runs one small factorisation after another."""
    z = system.shape[0]
    tableau = jnp.concatenate([system, rhs], axis=1)  # (Z, Z + m)
    for k in range(z):
        pivot_row = tableau[k] / tableau[k, k]
        tableau = (tableau - tableau[:, k:k + 1] * pivot_row[None, :]).at[k].set(pivot_row)
    return tableau[:, z:]


def solve_zones(air_system: jax.Array, coupling: jax.Array, mass_diag: jax.Array,
                rhs: jax.Array) -> jax.Array:
    """The multi-zone network solve with the mass nodes eliminated first.

    The (2Z, 2Z) system is ``[[S_aa, diag(c)], [diag(c), diag(m)]]``: each mass node couples only
    to its own air node, so ``x_m = (r_m - c x_a) / m`` and the air nodes solve the (Z, Z)
    Schur complement ``(S_aa - diag(c^2 / m)) x_a = r_a - c r_m / m``, still strictly diagonally
    dominant (``c^2 / m < |c|``), by :func:`gauss_jordan`.

    Args:
        air_system: (Z, Z) ``S_aa``; coupling: (Z,) ``c``; mass_diag: (Z,) ``m``.
        rhs: (2Z, m) right-hand sides, air rows then mass rows.

    Returns:
        (2Z, m) solutions, air then mass nodes.
    """
    z = mass_diag.shape[0]
    r_air, r_mass = rhs[:z], rhs[z:]
    schur = air_system - jnp.diag(coupling * coupling / mass_diag)
    x_air = gauss_jordan(schur, r_air - (coupling / mass_diag)[:, None] * r_mass)
    return jnp.concatenate([x_air, (r_mass - coupling[:, None] * x_air) / mass_diag[:, None]])


def thermal_step(temps: jax.Array, t_out: jax.Array, q_air: jax.Array, q_mass: jax.Array,
                 occupancy: jax.Array, heating_sp: jax.Array, cooling_sp: jax.Array,
                 b: BuildingParams) -> tuple[jax.Array, jax.Array]:
    """One 15-minute backward-Euler step of the RC network with an ideal thermostat.

    Solves ``(C + dt L) x' = C x + dt (g T_out + q + E Q)`` where ``L`` is the conductance
    matrix, ``g`` the conductances to outdoors and ``Q`` (Z,) the HVAC heat into each air node,
    chosen (projected Jacobi, exact for one zone) so that each air temperature ends the step
    inside [heating_sp, cooling_sp] when the capacity allows.

    Args:
        temps: (2Z,) air then mass node temperatures, degC.
        t_out: () outdoor temperature; q_air, q_mass: (Z,) heat gains in W; occupancy: ().
        heating_sp, cooling_sp: () setpoints in degC.

    Returns:
        ``(temps' (2Z,), Q (Z,) W, positive when heating)``.
    """
    z = b.c_air.shape[0]
    g_air = b.ua_window + b.ua_vent * occupancy
    l_aa = jnp.diag(g_air + b.ua_air_mass + b.ua_zone.sum(1)) - b.ua_zone
    cap = jnp.concatenate([b.c_air, b.c_mass])
    rhs = cap * temps + DT_SECONDS * (jnp.concatenate([g_air, b.ua_wall]) * t_out
                                      + jnp.concatenate([q_air, q_mass]))
    inject = DT_SECONDS * jnp.concatenate([jnp.eye(z), jnp.zeros((z, z))])
    rhs = jnp.concatenate([rhs[:, None], inject], axis=1)
    coupling, mass_diag = -DT_SECONDS * b.ua_air_mass, b.c_mass + DT_SECONDS * (b.ua_wall + b.ua_air_mass)
    if z == 1:
        sol = solve_network(jnp.block([[b.c_air + DT_SECONDS * l_aa, coupling[:, None]],
                                       [coupling[None, :], mass_diag[:, None]]]), rhs)
    else:
        sol = solve_zones(jnp.diag(b.c_air) + DT_SECONDS * l_aa, coupling, mass_diag, rhs)
    free, response = sol[:, 0], sol[:, 1:]           # (2Z,), (2Z, Z)
    gain = response[:z]                              # (Z, Z) air temperature per W
    own = jnp.diag(gain)
    q = jnp.zeros(z)
    for _ in range(1 if z == 1 else 4):
        others = free[:z] + gain @ q - own * q
        q = (jnp.clip((heating_sp - others) / own, 0.0, b.heat_capacity)
             - jnp.clip((others - cooling_sp) / own, 0.0, b.cool_capacity))
    return free + response @ q, q


def perimeter_loads(t_out: jax.Array, solar: jax.Array, occupancy: jax.Array,
                    heating_sp: jax.Array, cooling_sp: jax.Array,
                    b: BuildingParams) -> tuple[jax.Array, jax.Array]:
    """Quasi-steady ``(heating, cooling)`` loads in W of the zones the model leaves out.

    They float at ``T_eq = T_out + gains / perimeter_ua`` and are held inside the setpoints.
    Zero when ``perimeter_ua`` is 0 (the 5-zone surrogate models every zone).
    """
    gains = solar + b.perimeter_gain * occupancy
    load = b.perimeter_ua * t_out + gains
    return (jnp.maximum(b.perimeter_ua * heating_sp - load, 0.0),
            jnp.maximum(load - b.perimeter_ua * cooling_sp, 0.0))


def hvac_power(q: jax.Array, perimeter: tuple[jax.Array, jax.Array], t_out: jax.Array,
               occupancy: jax.Array, b: BuildingParams) -> jax.Array:
    """Building HVAC electric power in W (): fans plus delivered heat over its COP.

    Args:
        q: (Z,) W HVAC heat into each zone (heating > 0); perimeter: ``(heating, cooling)`` W
            of the unmodelled zones; t_out: () degC; occupancy: () fraction.
    """
    heat = jnp.sum(jnp.maximum(q, 0.0)) + perimeter[0]
    cool = jnp.sum(jnp.maximum(-q, 0.0)) + perimeter[1]
    cool_ratio = b.cool_elec_ratio * jnp.maximum(1.0 + b.cool_elec_slope * (t_out - 25.0), 0.2)
    return (b.fan_base + b.fan_occupied * occupancy + b.load_fan_ratio * (heat + cool)
            + b.heat_elec_ratio * heat + cool_ratio * cool)


def comfort_violation(zone_temps: jax.Array, day_of_year: jax.Array) -> jax.Array:
    """Sum over zones (Z,) of degrees outside Sinergym's comfort range on ``day_of_year``."""
    summer = (day_of_year >= SUMMER_DAYS[0]) & (day_of_year <= SUMMER_DAYS[1])
    low = jnp.where(summer, 23.0, 20.0)
    high = jnp.where(summer, 26.0, 23.5)
    return jnp.sum(jnp.maximum(low - zone_temps, 0.0) + jnp.maximum(zone_temps - high, 0.0))


def linear_reward(power: jax.Array, violation: jax.Array,
                  params: EnvParams) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Sinergym's LinearReward: ``(reward, energy_term, comfort_term)`` (scalars)."""
    energy = -params.reward_weight * params.lambda_energy * power
    comfort = -(1.0 - params.reward_weight) * params.lambda_temperature * violation
    return energy + comfort, energy, comfort


def zone_humidity(zone_temps: jax.Array, weather: hw.Weather, people: jax.Array,
                  b: BuildingParams) -> jax.Array:
    """Zone relative humidity (Z,) in %: outdoor humidity ratio plus occupants' moisture."""
    w = (hw.humidity_ratio(weather.temperature, weather.humidity)
         + b.latent_per_person * people / b.floor_area * 100.0)
    return hw.relative_humidity(zone_temps, w)


class HVACEnv(environment.Environment[EnvState, EnvParams]):
    """gymnax environment of a ``num_zones``-zone office (1 or 5) under Sinergym's design."""

    def __init__(self, num_zones: int = 1):
        super().__init__()
        if num_zones not in (1, 5):
            raise ValueError(f"num_zones: expected 1 or 5, got {num_zones}")
        self.num_zones = num_zones
        self.heating = jnp.asarray(HEATING_SETPOINTS, jnp.float32)
        self.cooling = jnp.asarray(COOLING_SETPOINTS, jnp.float32)

    @property
    def name(self) -> str:
        return f"HVAC-{self.num_zones}Zone-v0"

    @property
    def num_actions(self) -> int:
        return len(HEATING_SETPOINTS)

    @property
    def default_params(self) -> EnvParams:
        return make_params(self.num_zones)

    def hours(self, time: jax.Array, params: EnvParams) -> jax.Array:
        """Hours since 1 January after ``time`` steps of the episode."""
        return (params.start_day - 1) * 24.0 + time * DT_HOURS

    def observe_at(self, state: EnvState, params: EnvParams) -> jax.Array:
        """Observation (D,) float32 of ``state``; see :func:`feature_names` for the order."""
        hours = self.hours(state.time, params)
        weather = hw.weather_at(hours, state.temp_noise, state.cloud_noise, params.weather)
        occ = hw.occupancy_fraction(hours, params.weather, params.building.occupancy)
        return self._observe(state, params, hours, weather, occ)

    def _observe(self, state: EnvState, params: EnvParams, hours: jax.Array, weather: hw.Weather,
                 occ: jax.Array) -> jax.Array:
        """:meth:`observe_at` given the weather and occupancy at ``hours`` (the state's time)."""
        _, month, day, hour = hw.calendar(hours)
        b = params.building
        people = b.people_peak * occ
        zone_temps = state.temps[: self.num_zones]
        obs = jnp.concatenate([
            jnp.stack([month, day, hour]).astype(jnp.float32),
            jnp.stack([weather.temperature, weather.humidity, weather.wind_speed,
                       weather.wind_direction, weather.diffuse, weather.direct]),
            zone_temps, zone_humidity(zone_temps, weather, people, b), people,
            jnp.stack([state.heating_setpoint, state.cooling_setpoint, jnp.zeros(()),
                       state.power, state.power * DT_SECONDS]),
        ])
        return obs.astype(jnp.float32)

    def get_obs(self, state: EnvState, params: EnvParams | None = None, key=None) -> jax.Array:
        return self.observe_at(state, self.default_params if params is None else params)

    def reset_env(self, key: jax.Array, params: EnvParams) -> tuple[jax.Array, EnvState]:
        temp_noise, cloud_noise = hw.init_noise(key, params.weather)
        b = params.building
        state = EnvState(
            time=0,
            temps=jnp.full((2 * self.num_zones,), b.initial_temperature, jnp.float32),
            temp_noise=temp_noise, cloud_noise=cloud_noise,
            heating_setpoint=self.heating[8], cooling_setpoint=self.cooling[8],
            power=jnp.float32(0.0), q_hvac=jnp.zeros(self.num_zones, jnp.float32),
        )
        return self.observe_at(state, params), state

    def step_env(self, key: jax.Array, state: EnvState, action: jax.Array,
                 params: EnvParams) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, dict]:
        """Advance 15 minutes under setpoint pair ``action`` (int in [0, 10))."""
        b = params.building
        heating_sp, cooling_sp = self.heating[action], self.cooling[action]
        time = state.time + 1
        hours = self.hours(time, params)
        temp_noise, cloud_noise = hw.step_noise(key, state.temp_noise, state.cloud_noise,
                                                params.weather, DT_HOURS)
        weather = hw.weather_at(hours, temp_noise, cloud_noise, params.weather)
        occ = hw.occupancy_fraction(hours, params.weather, b.occupancy)
        solar, solar_perimeter = solar_gains(weather, b)
        internal = b.base_gain + b.occupied_gain * occ
        q_air = (1 - b.solar_to_mass) * solar + (1 - b.internal_to_mass) * internal
        q_mass = b.solar_to_mass * solar + b.internal_to_mass * internal
        temps, q = thermal_step(state.temps, weather.temperature, q_air, q_mass, occ,
                                heating_sp, cooling_sp, b)
        perimeter = perimeter_loads(weather.temperature, solar_perimeter, occ, heating_sp,
                                    cooling_sp, b)
        power = hvac_power(q, perimeter, weather.temperature, occ, b)
        doy, _, _, _ = hw.calendar(hours)
        violation = comfort_violation(temps[: self.num_zones], doy)
        reward, energy_term, comfort_term = linear_reward(power, violation, params)
        state = EnvState(time=time, temps=temps, temp_noise=temp_noise, cloud_noise=cloud_noise,
                         heating_setpoint=heating_sp, cooling_setpoint=cooling_sp,
                         power=power, q_hvac=q)
        info = {"energy_term": energy_term, "comfort_term": comfort_term,
                "total_power_demand": power, "total_temperature_violation": violation}
        obs = self._observe(state, params, hours, weather, occ)
        return obs, state, reward.astype(jnp.float32), jnp.bool_(False), info

    def is_terminated(self, state: EnvState, params: EnvParams) -> jax.Array:
        return jnp.bool_(False)

    def action_space(self, params: EnvParams | None = None) -> spaces.Discrete:
        return spaces.Discrete(len(HEATING_SETPOINTS))

    def observation_space(self, params: EnvParams | None = None) -> spaces.Box:
        return spaces.Box(-1e9, 1e9, (len(feature_names(self.num_zones)),), jnp.float32)


def make_params(num_zones: int = 1, climate: str = "hot", start_day: int = 1,
                num_days: float = 365.0, building: BuildingParams | None = None) -> EnvParams:
    """EnvParams for an episode of ``num_days`` days starting on ``start_day`` (1..365).

    Raises:
        ValueError: unknown climate, start day or length out of range.
    """
    if climate not in hw.CLIMATES:
        raise ValueError(f"climate: unknown {climate!r}; valid: {', '.join(hw.CLIMATES)}")
    if not 1 <= start_day <= 365:
        raise ValueError(f"start_day: expected 1..365, got {start_day}")
    if num_days <= 0:
        raise ValueError(f"num_days: expected > 0, got {num_days}")
    if building is None:
        building = building_1zone() if num_zones == 1 else building_5zone()
    return EnvParams(weather=hw.CLIMATES[climate], building=building,
                     max_steps_in_episode=int(round(num_days * STEPS_PER_DAY)),
                     start_day=start_day)


def make_1zone() -> tuple[HVACEnv, EnvParams]:
    """``HVAC-1Zone-v0``: the env and its default (hot climate, full-year) params."""
    env = HVACEnv(1)
    return env, env.default_params


def make_5zone() -> tuple[HVACEnv, EnvParams]:
    """``HVAC-5Zone-v0``: the env and its default (hot climate, full-year) params."""
    env = HVACEnv(5)
    return env, env.default_params
