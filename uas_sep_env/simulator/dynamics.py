"""Speed-controlled point-mass dynamics along fixed routes, 1 s step."""

from __future__ import annotations

import torch

from uas_sep_env.constants import MAX_SPEED_MPS, MIN_SPEED_MPS, SPEED_STEP_MPS

__all__ = ["action_to_speed_change", "next_speed", "SPEED_CHANGE_OF_CODE"]

SPEED_CHANGE_OF_CODE = (-1.0, 0.0, 1.0)
"""Action code ``c`` in {0, 1, 2} commands the speed change ``c - 1`` in {-1, 0, +1}."""


def action_to_speed_change(action_code: torch.Tensor, dtype: torch.dtype | None = None) -> torch.Tensor:
    """Map action codes ``{0, 1, 2}`` to speed-change commands ``{-1., 0., +1.}``."""
    return (action_code - 1).to(torch.get_default_dtype() if dtype is None else dtype)


def next_speed(speed_mps: torch.Tensor, speed_change: torch.Tensor) -> torch.Tensor:
    """Speed after one step: ``clip(v + 2.57 a, 7.5, 36)`` m/s (the airframe's envelope).

    Args:
        speed_mps: ``(...)`` current ground speeds.
        speed_change: ``(...)`` commands in {-1, 0, +1}.
    """
    return torch.clamp(torch.add(speed_mps, speed_change, alpha=SPEED_STEP_MPS), MIN_SPEED_MPS, MAX_SPEED_MPS)
