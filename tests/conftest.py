"""Shared fixtures: the tiny NSAC run every training test builds on, as config fields or flags.

``tiny(updates, **overrides)`` -> NSACConfig fields (without ``env``) of a run of ``updates``
updates of 4 envs x 16 steps, 3 rules of at most 2 conditions; ``tiny_flags(updates, ...)`` ->
the same run as ``nsac train`` flags.
"""

import os

import jax
import pytest

SHAPE = dict(num_envs=4, rollout_steps=16, num_rules=3, max_conditions=2)
FLAG_OF = {"num_envs": "--num-envs", "rollout_steps": "--rollout-steps", "num_rules": "--rules",
           "max_conditions": "--max-conditions", "total_steps": "--total-steps"}


def tiny_fields(updates: int = 3, **overrides) -> dict:
    fields = {**SHAPE, **overrides}
    fields.setdefault("total_steps", fields["num_envs"] * fields["rollout_steps"] * updates)
    return fields


def tiny_flag_list(updates: int = 3, **overrides) -> list[str]:
    return [a for k, v in tiny_fields(updates, **overrides).items() for a in (FLAG_OF[k], str(v))]


@pytest.fixture
def tiny():
    return tiny_fields


@pytest.fixture
def tiny_flags():
    return tiny_flag_list


@pytest.fixture(scope="session", autouse=True)
def compilation_cache(tmp_path_factory):
    """One persistent XLA compilation cache for the whole session, fresh each session: the many
    tests that train the same tiny run (in-process or through ``nsac`` subprocesses, which inherit
    the variable) compile it once instead of once per test."""
    path = str(tmp_path_factory.mktemp("xla_cache"))
    os.environ["JAX_COMPILATION_CACHE_DIR"] = path
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    yield
