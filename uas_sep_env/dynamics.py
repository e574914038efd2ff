"""Speed-controlled point-mass dynamics along fixed routes, 1 s step."""

from __future__ import annotations

import torch

from uas_sep_env.constants import MAX_SPEED_MPS, MIN_SPEED_MPS, SPEED_STEP_MPS, STEP_S

__all__ = ["action_to_speed_change", "next_speed", "SPEED_CHANGE_OF_CODE"]

SPEED_CHANGE_OF_CODE = (-1.0, 0.0, 1.0)
"""Action code ``c`` in {0, 1, 2} commands the speed change ``c - 1`` in {-1, 0, +1}."""


def action_to_speed_change(action_code: torch.Tensor) -> torch.Tensor:
    """Map action codes ``{0, 1, 2}`` to speed-change commands ``{-1., 0., +1.}`` (float)."""
    return action_code.to(torch.get_default_dtype()) - 1.0


def next_speed(speed_mps: torch.Tensor, speed_change: torch.Tensor) -> torch.Tensor:
    """Speed after one step: ``clip(v + 2.57 a, 7.5, 36)`` m/s (the airframe's envelope).

    Args:
        speed_mps: ``(...)`` current ground speeds.
        speed_change: ``(...)`` commands in {-1, 0, +1}.
    """
    return torch.clamp(speed_mps + SPEED_STEP_MPS * speed_change, MIN_SPEED_MPS, MAX_SPEED_MPS)


def advance_along_route(along_m: torch.Tensor, speed_mps: torch.Tensor,
                        moving: torch.Tensor) -> torch.Tensor:
    """Arc length after one step at the (new) speed; aircraft not ``moving`` stay put."""
    return along_m + torch.where(moving, speed_mps * STEP_S, torch.zeros_like(speed_mps))
