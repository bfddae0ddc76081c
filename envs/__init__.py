"""Jittable environments with gymnax 1.x's functional API, and their feature/action names."""

from envs.registry import EnvSpec, list_envs, make, register, spec

__all__ = ["EnvSpec", "list_envs", "make", "register", "spec"]
