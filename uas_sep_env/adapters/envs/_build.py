"""Shared construction of the simulator from user-facing arguments."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch

from uas_sep_env.config import SensingConfig
from uas_sep_env.cost import CostFunction
from uas_sep_env.reward import RewardFunction
from uas_sep_env.scenario import Scenario, default_scenario, load_scenario
from uas_sep_env.simulator.core import BatchedAirspace, ScenarioSource
from uas_sep_env.stages.base import Stage
from uas_sep_env.stages.plan import StagePlan, as_plan

__all__ = ["make_airspace", "resolve_scenario"]


def resolve_scenario(scenario: Scenario | ScenarioSource | str | Path | None) -> Scenario | ScenarioSource:
    """``None`` -> the default scenario; a path -> :func:`load_scenario`; objects pass through."""
    if scenario is None:
        return default_scenario()
    if isinstance(scenario, str | Path):
        return load_scenario(scenario)
    if isinstance(scenario, Scenario | ScenarioSource):
        return scenario
    raise TypeError("scenario must be None, a Scenario, a ScenarioSource or a path to a "
                    f".json/.toml file, got {type(scenario).__name__}")


def make_airspace(scenario: Scenario | ScenarioSource | str | Path | None, num_envs: int,
                  sensing_range_m: float, num_intruders: int, reward_fn: RewardFunction | None,
                  device: torch.device | str, cost_fn: CostFunction | None = None,
                  kernel: str = "auto", stages: StagePlan | Sequence[Stage] | None = None) -> BatchedAirspace:
    """Build a :class:`BatchedAirspace` from the envs' keyword arguments (``stages``: a
    sequence of stages, innermost first, or a :class:`StagePlan`; compiled here, once)."""
    return BatchedAirspace(
        resolve_scenario(scenario), num_envs=num_envs,
        sensing=SensingConfig(sensing_range_m=sensing_range_m, num_intruders=num_intruders),
        reward_fn=reward_fn, device=device, cost_fn=cost_fn, kernel=kernel, stages=as_plan(stages),
    )
