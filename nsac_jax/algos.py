"""The learners ``nsac train --algo`` selects: each is a config class and a trainer builder.

A trainer offers ``init(key) -> state``, ``run(state, num_updates) -> (state, metrics)`` (one
``lax.scan``; metrics hold at least ``env_steps`` and ``return_mean`` per update),
``greedy(state, obs [M, d]) -> actions [M]`` and ``policy_json(state, spec) -> dict | None``
(a policy file for one seed's state, or None where the learner has no file format), plus the
fields ``config``, ``env``, ``env_params``. Every trainer method is a pure function to ``jit``
and ``vmap`` over seeds.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from nsac_jax.config import NSACConfig
from nsac_jax.train import make_trainer


@dataclasses.dataclass(frozen=True)
class Algo:
    name: str
    config_cls: type
    make_trainer: Callable[[Any], Any]
    description: str


ALGOS: dict[str, Algo] = {
    "nsac": Algo("nsac", NSACConfig, make_trainer, "neural critic + rule-ensemble actor (this package)"),
}
