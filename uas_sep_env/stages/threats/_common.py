"""Parameter checks and random streams shared by the threat-model stages."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch

from uas_sep_env.bounds import PAPER_BOUNDS, GNSSBounds
from uas_sep_env.filters.params import Parameter, check_parameter, parameter_max
from uas_sep_env.rng import combine
from uas_sep_env.simulator.sensing_threat import SensingThreat

from .._sensing_cache import cached_form
from ..base import ObservationStage
from ..context import StageContext

__all__ = ["intensity", "stream", "cached_sensing_threat", "PAPER_BOUNDS", "GNSSBounds", "parameter_max"]


def intensity(R: Any) -> Parameter:
    """``R`` in [0, 1], a number or a per-row tensor."""
    return check_parameter(R, "R", "unit")


def stream(ctx: StageContext, salt: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(key, step)`` ``(B,)`` int64: this stage's random stream for each row's episode."""
    if ctx.episode_key is None or ctx.step is None:
        raise RuntimeError("this threat model draws random numbers; its context needs "
                           "episode keys and a step counter")
    return combine(ctx.episode_key, salt), ctx.step


def cached_sensing_threat(stage: ObservationStage, tensors: tuple[Parameter, ...], settings: tuple[Any, ...],
                          num_rows: int, dtype: torch.dtype,
                          build: Callable[[], SensingThreat]) -> SensingThreat | None:
    """A threat stage's sensing form (:func:`uas_sep_env.stages._sensing_cache.cached_form`)."""
    return cached_form(stage, "_sensing_threat", tensors, settings, num_rows, dtype, build)
