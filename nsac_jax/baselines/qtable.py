"""Tabular Q-learning: native on integer observations (Blackjack-v1, Postman-v0), on a uniform
grid for continuous ones (the classic-control tasks, the HVAC surrogates), as the paper's
Q-table column did.

**Encoding.** Each observation feature becomes an integer code: ``native`` mode uses the
integer value minus the observation space's lower bound (``radix = high - low + 1``);
``uniform`` mode splits ``[low, high]`` (the env's bounds, replaced by ``BOUNDS`` or
``HVAC_FEATURE_BOUNDS`` where the env's are infinite or loose) into ``bins`` equal cells, values outside going to the edge cells. The
codes form one state index by mixed radix when the product of the radices is at most
``max_table_size``; otherwise they are hashed (32-bit FNV-1a over the codes, modulo
``max_table_size``), so distinct states may share a row. ``discretization = "auto"`` is native
for the ids in ``INTEGER_ENVS``, uniform otherwise.

**Learning.** ``num_envs`` envs step ``rollout_steps`` times with the epsilon-greedy policy
(epsilon linear from ``exploration_initial_eps`` to ``exploration_final_eps`` over
``exploration_fraction`` of ``total_steps``); then the steps are replayed in time order, each
applying ``Q(s,a) += alpha (r + gamma (1 - terminated) max Q(s') - Q(s,a))`` for every env
(updates to the same (s, a) in one step are averaged). ``alpha`` is ``lr``
(``lr_schedule = "constant"``) or ``max(lr, 1 / n(s,a))`` with ``n`` the visit count (``"visits"``).
Every entry starts at ``q_init`` (0 by default, 60 on Postman; an optimistic value above every return makes
the greedy policy try each action of a visited state before it settles, Sutton & Barto 2.6).

**Policy file, format ``nsac-qtable/1``** (what ``policy_json`` returns)::

    {"format": "nsac-qtable/1", "env": "Blackjack-v1",
     "feature_names": [...], "action_names": [...],
     "encoding": {"mode": "native" | "uniform", "low": [...], "high": [...],
                  "radix": [...], "hashed": false, "table_size": 560},
     "rows": {"<state index>": [q_0, ..., q_{A-1}], ...},
     "action_mask": true,  # only when trained with action masks
     "q_init": 60.0,       # only when not 0: the value of every entry never updated
     "producer": "nsac_jax 0.1.0"}

Only visited rows are stored; a missing row is all ``q_init`` (0 when the file has none). The greedy action of ``obs`` is the
arg-max (lowest index on ties) of the row of ``state_index(encoding, obs)`` over the legal actions;
:class:`QTablePolicy` loads a file and acts with plain numpy, bit-for-bit like the trainer.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from nsac_jax.baselines.common import BaselineConfig, BaselineTrainer, all_finite, epsilon_greedy, linear_schedule
from nsac_jax.core.rules import masked_logits
from nsac_jax.learning.protocol import build_learner, train_function
from nsac_jax.learning.rollout import EnvRunner, collect, recent_return, reset_runner
from nsac_jax.util.configfields import check_choice, check_float, check_int
from nsac_jax.util.hashing import fnv1a

FORMAT = "nsac-qtable/1"
MODES = ("auto", "native", "uniform")
LR_SCHEDULES = ("constant", "visits")
INTEGER_ENVS = ("Blackjack-v1", "Postman-v0")
# Grid bounds where the env's own are infinite or far wider than what episodes visit.
BOUNDS: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {
    "CartPole-v1": ((-2.4, -3.0, -0.2095, -3.5), (2.4, 3.0, 0.2095, 3.5)),
}
# HVAC surrogates: per-feature ranges (matched on the name or its ``_<name>`` suffix), from a
# year of random-policy steps of HVAC-1Zone-v0 (their observation space is +-1e9).
HVAC_FEATURE_BOUNDS: dict[str, tuple[float, float]] = {
    "month": (1, 12), "day_of_month": (1, 31), "hour": (0, 23), "outdoor_temperature": (0, 45),
    "outdoor_humidity": (10, 95), "wind_speed": (0, 10), "wind_direction": (0, 360),
    "diffuse_solar_radiation": (0, 300), "direct_solar_radiation": (0, 900), "air_temperature": (15, 32),
    "air_humidity": (10, 55), "people_occupant": (0, 20), "heating_setpoint": (12, 21),
    "cooling_setpoint": (23.25, 30), "co2_emission": (0, 1), "HVAC_electricity_demand_rate": (0, 20_000),
    "total_electricity_HVAC": (0, 1.8e7),
}


@dataclasses.dataclass(frozen=True)
class QTableConfig(BaselineConfig):
    """Q-learning settings; ``None`` fields take the env's default (``QTableConfig.ZOO``: ours,
    the zoo has no tabular learner):

    | env | bins | lr | lr_schedule | gamma | total_steps |
    | --- | --- | --- | --- | --- | --- |
    | CartPole-v1 | 10 | 0.1 | constant | 0.99 | 500k |
    | Acrobot-v1 | 6 | 0.1 | constant | 0.99 | 1M |
    | MountainCar-v0 | 20 | 0.1 | constant | 0.99 | 1M |
    | Blackjack-v1 (native) | - | 0.001 | visits | 1.0 | 1M |
    | Postman-v0, Postman-Fixed-v0 (native, hashed; q_init 60) | - | 0.1 | constant | 0.99 | 2M |
    | others | 4 | 0.1 | constant | 0.99 | 1M |

    Postman's ``q_init`` 60 (three deliveries of 20, above every return): from 0, Postman-Fixed-v0
    (optimum 39.00) reached 33.22 +- 0.02 (2 seeds x 2M), one route 6 steps too long from every
    start, its alternatives never tried often enough to be learned; from 60, 38.78 +- 0.07.
    """

    ZOO: ClassVar[dict[str, dict[str, Any]]] = {
        "CartPole-v1": dict(bins=10, total_steps=500_000),
        "Acrobot-v1": dict(bins=6),
        "MountainCar-v0": dict(bins=20),
        "Blackjack-v1": dict(lr=0.001, lr_schedule="visits", gamma=1.0),
        "Postman-v0": dict(total_steps=2_000_000, q_init=60.0),
    }
    DEFAULTS: ClassVar[dict[str, Any]] = dict(bins=4, lr=0.1, lr_schedule="constant", gamma=0.99, total_steps=1_000_000,
                                              q_init=0.0)

    env: str = "CartPole-v1"
    num_envs: int = 8
    rollout_steps: int = 16
    total_steps: int | None = None
    lr: float | None = None
    lr_schedule: str | None = None
    gamma: float | None = None
    exploration_initial_eps: float = 1.0
    exploration_final_eps: float = 0.05
    exploration_fraction: float = 0.5
    discretization: str = "auto"
    bins: int | None = None
    max_table_size: int = 2**20
    q_init: float | None = None

    def validate(self, spec=None) -> QTableConfig:
        super().validate(spec)
        check_float("lr", self.lr, 0.0, 1.0, low_open=True)
        check_choice("lr_schedule", self.lr_schedule, LR_SCHEDULES)
        for name in ("gamma", "exploration_initial_eps", "exploration_final_eps", "exploration_fraction"):
            check_float(name, getattr(self, name), 0.0, 1.0)
        check_choice("discretization", self.discretization, MODES)
        check_int("bins", self.bins, 1)
        check_int("max_table_size", self.max_table_size, 1, 2**26)
        check_float("q_init", self.q_init, -1e6, 1e6)
        return self

    @property
    def mode(self) -> str:
        if self.discretization != "auto":
            return self.discretization
        import envs

        return "native" if envs.family(self.env) in INTEGER_ENVS else "uniform"


# ----------------------------------------------------------------------------------------------
# Encoding (shared by the trainer, in jnp, and QTablePolicy, in numpy: the same float32/uint32 ops).


def make_encoding(config: QTableConfig, env, env_params, spec) -> dict[str, Any]:
    """The ``encoding`` object of the policy file for this config and env."""
    space = env.observation_space(env_params)
    low = np.broadcast_to(np.asarray(space.low, np.float64), space.shape).reshape(-1)
    high = np.broadcast_to(np.asarray(space.high, np.float64), space.shape).reshape(-1)
    if config.env in BOUNDS:
        low, high = np.asarray(BOUNDS[config.env][0], np.float64), np.asarray(BOUNDS[config.env][1], np.float64)
    elif config.env.startswith("HVAC-"):
        names = spec.feature_names
        pairs = [next(b for k, b in HVAC_FEATURE_BOUNDS.items() if n == k or n.endswith("_" + k)) for n in names]
        low, high = np.asarray(pairs, np.float64).T
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise ValueError(f"env: {config.env!r} has unbounded observations; add its grid bounds to qtable.BOUNDS")
    mode = config.mode
    if mode == "native":
        low, high = np.floor(low), np.ceil(high)
        radix = (high - low + 1).astype(np.int64)
    else:
        radix = np.full(low.shape, config.bins, np.int64)
    total = math.prod(int(r) for r in radix)
    hashed = total > config.max_table_size
    return {"mode": mode, "low": [float(v) for v in low], "high": [float(v) for v in high],
            "radix": [int(r) for r in radix], "hashed": bool(hashed),
            "table_size": int(config.max_table_size if hashed else total)}


def state_index(encoding: dict[str, Any], obs, xp=jnp):
    """Row indices [M] of observations [M, d] (``xp`` jax.numpy or numpy)."""
    f32 = xp.float32
    low, high = xp.asarray(encoding["low"], f32), xp.asarray(encoding["high"], f32)
    radix = xp.asarray(encoding["radix"], xp.int32)
    obs = xp.asarray(obs, f32)
    if encoding["mode"] == "native":
        codes = xp.round(obs - low).astype(xp.int32)
    else:
        codes = xp.floor((obs - low) / (high - low) * radix.astype(f32)).astype(xp.int32)
    codes = xp.clip(codes, 0, radix - 1)
    if encoding["hashed"]:
        return (fnv1a(codes, xp) % xp.uint32(encoding["table_size"])).astype(xp.int32)
    strides = np.concatenate([np.cumprod(np.asarray(encoding["radix"][::-1], np.int64))[::-1][1:], [1]])
    return xp.sum(codes * xp.asarray(strides, xp.int32), axis=-1).astype(xp.int32)


@struct.dataclass
class QTableState:
    runner: EnvRunner
    q: jax.Array       # [table_size, A]
    visits: jax.Array  # [table_size, A] int32
    key: jax.Array
    update: jax.Array


@dataclasses.dataclass(frozen=True)
class QTableTrainer(BaselineTrainer):
    encoding: dict = dataclasses.field(default_factory=dict, compare=False)

    def __hash__(self):
        return id(self)

    def index(self, obs):
        return state_index(self.encoding, obs)

    def init(self, key: jax.Array) -> QTableState:
        env_key, key = jax.random.split(key)
        runner = reset_runner(env_key, self.env, self.env_params, self.config.num_envs, self.masked)
        size = self.encoding["table_size"]
        return QTableState(runner, jnp.full((size, self.num_actions), self.config.q_init, jnp.float32),
                           jnp.zeros((size, self.num_actions), jnp.int32), key, jnp.zeros((), jnp.int32))

    def update(self, state: QTableState, _=None):
        c = self.config
        key, rollout_key = jax.random.split(state.key)
        steps_before = state.update * c.steps_per_update
        progress = steps_before / max(c.exploration_fraction * c.total_steps, 1e-9)
        eps = linear_schedule(c.exploration_initial_eps, progress, c.exploration_final_eps)
        table = state.q

        def act(k, obs, mask):
            return epsilon_greedy(k, table[self.index(obs)], self.legal(mask), eps)

        runner, traj = collect(rollout_key, self.env, self.env_params, state.runner, act, c.rollout_steps)

        def learn(carry, t):
            q, visits = carry
            s, s2 = self.index(t.obs), self.index(t.next_obs)
            a = t.action
            next_q = jnp.max(masked_logits(q[s2], self.legal(t.next_mask)), axis=-1)
            target = t.reward + c.gamma * (1.0 - t.terminated.astype(jnp.float32)) * next_q
            td = target - q[s, a]
            same = (s[:, None] == s[None, :]) & (a[:, None] == a[None, :])
            share = 1.0 / jnp.sum(same, axis=1)
            n = visits[s, a] + 1
            alpha = c.lr if c.lr_schedule == "constant" else jnp.maximum(c.lr, 1.0 / n)
            q = q.at[s, a].add(alpha * td * share)
            return (q, visits.at[s, a].add(1)), jnp.mean(jnp.abs(td))

        (q, visits), td = jax.lax.scan(learn, (state.q, state.visits), traj)
        metrics = {
            "env_steps": (state.update + 1) * c.steps_per_update,
            "return_mean": recent_return(runner),
            "td_error": td.mean(),
            "epsilon": eps,
            "finite": all_finite(q),
        }
        return QTableState(runner, q, visits, key, state.update + 1), metrics

    def greedy(self, state: QTableState, obs: jax.Array, mask: jax.Array | None = None) -> jax.Array:
        return jnp.argmax(masked_logits(state.q[self.index(obs)], mask), axis=-1).astype(jnp.int32)

    def sample(self, state: QTableState, key: jax.Array, obs: jax.Array, mask: jax.Array | None = None) -> jax.Array:
        """Epsilon-greedy at the final ``exploration_final_eps``: obs [M, d], mask [M, A] -> [M]."""
        return epsilon_greedy(key, state.q[self.index(obs)], mask, self.config.exploration_final_eps)[0]

    def policy_json(self, state: QTableState) -> dict:
        """The ``nsac-qtable/1`` file of one seed's state (visited rows only)."""
        from nsac_jax import __version__

        q, visits = np.asarray(state.q), np.asarray(state.visits)
        rows = np.flatnonzero(visits.sum(axis=1) > 0)
        return {"format": FORMAT, "env": self.config.env, "feature_names": list(self.spec.feature_names),
                "action_names": list(self.spec.action_names), "encoding": self.encoding,
                "rows": {str(int(i)): [float(v) for v in q[i]] for i in rows},
                **({"action_mask": True} if self.masked else {}),
                **({"q_init": float(self.config.q_init)} if self.config.q_init else {}),
                "producer": f"nsac_jax {__version__}"}


@dataclasses.dataclass(frozen=True)
class QTablePolicy:
    """A loaded ``nsac-qtable/1`` file: ``act(obs [d] or [M, d])`` with numpy only."""

    env: str
    feature_names: tuple[str, ...]
    action_names: tuple[str, ...]
    encoding: dict
    rows: dict[int, np.ndarray]
    action_mask: bool = False
    q_init: float = 0.0

    @classmethod
    def from_dict(cls, data: dict) -> QTablePolicy:
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ValueError(f"policy: expected format {FORMAT!r}, got {data.get('format') if isinstance(data, dict) else data!r}")
        num_actions = len(data["action_names"])
        rows = {int(k): np.asarray(v, np.float32) for k, v in data["rows"].items()}
        if any(v.shape != (num_actions,) for v in rows.values()):
            raise ValueError(f"policy: every row needs {num_actions} values")
        mask = data.get("action_mask", False)
        if not isinstance(mask, bool):
            raise ValueError(f"policy: action_mask: expected true or false, got {mask!r}")
        q_init = data.get("q_init", 0.0)
        check_float("policy: q_init", q_init, -1e6, 1e6)  # the config's range
        return cls(data["env"], tuple(data["feature_names"]), tuple(data["action_names"]), data["encoding"], rows, mask,
                   float(q_init))

    @classmethod
    def load(cls, path) -> QTablePolicy:
        return cls.from_dict(json.loads(Path(path).read_text()))

    def q_values(self, obs) -> np.ndarray:
        obs = np.atleast_2d(np.asarray(obs, np.float32))
        idx = state_index(self.encoding, obs, xp=np)
        unvisited = np.full(len(self.action_names), self.q_init, np.float32)
        return np.stack([self.rows.get(int(i), unvisited) for i in idx])

    def act(self, obs, mask=None, allow_unmasked: bool = False) -> np.ndarray:
        """Greedy legal actions [M] of obs [M, d]; ``mask`` [M, A] bool, needed where the table
        was trained with masks unless ``allow_unmasked``."""
        q = self.q_values(obs)
        if mask is None and self.action_mask and not allow_unmasked:
            raise ValueError("mask: this Q-table was trained with action masks; pass the env's legal actions")
        return np.argmax(q if mask is None else np.where(np.asarray(mask, bool), q, -np.inf), axis=-1)


def make_trainer(config: QTableConfig) -> QTableTrainer:
    base = build_learner(QTableTrainer, QTableConfig, config)
    return dataclasses.replace(base, encoding=make_encoding(config, base.env, base.env_params, base.spec))


def make_train(config: QTableConfig):
    """``train(key) -> TrainResult``, to ``jit``/``vmap`` over seeds."""
    return train_function(make_trainer(config))
