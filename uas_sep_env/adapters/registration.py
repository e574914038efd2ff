"""Idempotent Gymnasium registration of ``UASSep-v0``."""

from __future__ import annotations

import gymnasium as gym

__all__ = ["register_envs", "ENV_ID"]

ENV_ID = "UASSep-v0"


def register_envs() -> None:
    """Register ``UASSep-v0`` (single env and ``vector_entry_point``) once."""
    if ENV_ID in gym.registry:
        return
    gym.register(
        id=ENV_ID,
        entry_point="uas_sep_env.adapters.envs.gym_env:UASSepEnv",
        vector_entry_point="uas_sep_env.adapters.envs.vector_env:UASSepVectorEnv",
        disable_env_checker=False,
    )
