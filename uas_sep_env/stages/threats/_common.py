"""Parameter checks and random streams shared by the threat-model stages."""

from __future__ import annotations

from typing import Any

import torch

from uas_sep_env.bounds import PAPER_BOUNDS, GNSSBounds
from uas_sep_env.filters.params import Parameter, check_parameter, parameter_max
from uas_sep_env.rng import combine

from ..context import StageContext

__all__ = ["intensity", "stream", "PAPER_BOUNDS", "GNSSBounds", "parameter_max"]


def intensity(R: Any) -> Parameter:
    """``R`` in [0, 1], a number or a per-row tensor."""
    return check_parameter(R, "R", "unit")


def stream(ctx: StageContext, salt: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(key, step)`` ``(B,)`` int64: this stage's random stream for each row's episode."""
    if ctx.episode_key is None or ctx.step is None:
        raise RuntimeError("this threat model draws random numbers; its context needs "
                           "episode keys and a step counter")
    return combine(ctx.episode_key, salt), ctx.step
