"""Jittable environments with gymnax 1.x's functional API, and their feature/action names.

Each env module holds its own names; this file registers them (:mod:`envs.registry`).
"""

from envs import blackjack, classic_control, hvac, postman
from envs.registry import (
    EnvSpec,
    family,
    is_known,
    list_envs,
    make,
    register,
    register_prefix,
    registration,
    spec,
    unknown_message,
)

register(
    "Blackjack-v1",
    lambda: (blackjack.Blackjack(), blackjack.EnvParams(sab=True, natural=False)),
    blackjack.FEATURE_NAMES,
    blackjack.ACTION_NAMES,
)
register(
    "Postman-v0",
    lambda: (postman.Postman(), postman.EnvParams()),
    postman.feature_names(postman.EnvParams().num_letters),
    postman.ACTION_NAMES,
)
register(
    "Postman-Fixed-v0",
    lambda: (postman.Postman(), postman.EnvParams(layout=postman.FIXED_LAYOUT)),
    postman.feature_names(postman.EnvParams().num_letters),
    postman.ACTION_NAMES,
    family="Postman-v0",
)
register("HVAC-1Zone-v0", hvac.make_1zone, hvac.feature_names(1), hvac.ACTION_NAMES)
register("HVAC-5Zone-v0", hvac.make_5zone, hvac.feature_names(5), hvac.ACTION_NAMES)
for _id, (_features, _actions) in classic_control.NAMES.items():
    register(_id, classic_control.factory(_id), _features, _actions)


def _sinergym(env_id: str):
    """Real Sinergym/EnergyPlus (optional, heavy: imported on first use)."""
    from envs import sinergym_bridge

    env, params = sinergym_bridge.make(env_id)
    return env, params, env.feature_names, env.action_names


register_prefix("sinergym:", _sinergym, host_bound=True, help="sinergym:<Sinergym env id>")

__all__ = ["EnvSpec", "family", "is_known", "list_envs", "make", "register", "register_prefix", "registration", "spec",
           "unknown_message"]
