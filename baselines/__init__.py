"""Policies with one interface: non-learned baselines and the PPO attention policy."""

from __future__ import annotations

from uas_sep_env.baselines.policies import (
    ACCELERATE,
    DECELERATE,
    HOLD,
    HoldSpeed,
    Policy,
    RandomPolicy,
    RuleBasedConfig,
    RuleBasedPolicy,
)

__all__ = [
    "ACCELERATE",
    "DECELERATE",
    "HOLD",
    "HoldSpeed",
    "Policy",
    "RandomPolicy",
    "RuleBasedConfig",
    "RuleBasedPolicy",
]
