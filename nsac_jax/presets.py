"""Per-environment default settings for ``NSACConfig`` (from our experiments; see README)."""

from __future__ import annotations

from typing import Any

PRESETS: dict[str, dict[str, Any]] = {
    "CartPole-v1": {"total_steps": 500_000},
    "Acrobot-v1": {"total_steps": 1_000_000},
    "MountainCar-v0": {"total_steps": 1_000_000},
}


def preset(env: str) -> dict[str, Any]:
    """The overrides for ``env`` (empty for envs without a preset)."""
    return dict(PRESETS.get(env, {}))
