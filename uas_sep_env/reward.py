"""Per-aircraft rewards. The env takes any :class:`RewardFunction`; the default is D2MAV-A-like."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import torch

from uas_sep_env.constants import NMAC_DISTANCE_M

__all__ = ["RewardFunction", "SeparationReward"]


class RewardFunction(Protocol):
    """Maps one step's outcome to per-aircraft rewards.

    Args (all ``(B, N)``):
        nearest_separation_m: true distance to the nearest other active aircraft after the
            step (``inf`` when alone or no longer flying).
        speed_change: the command just applied, in {-1, 0, +1}.
        acted: aircraft that were flying at the start of the step (the ones rewarded).

    Returns:
        ``(B, N)`` rewards, zero where not ``acted``.
    """

    def __call__(self, nearest_separation_m: torch.Tensor, speed_change: torch.Tensor,
                 acted: torch.Tensor) -> torch.Tensor: ...


@dataclass(frozen=True)
class SeparationReward:
    """D2MAV-A-style reward (Brittain & Wei): for an aircraft at nearest separation ``d``,

    * ``-nmac_penalty`` if ``d < 100 m``;
    * ``-conflict_penalty * (conflict_radius_m - d) / (conflict_radius_m - 100)`` if
      ``100 <= d < conflict_radius_m`` (a proximity ramp from ``-conflict_penalty`` to 0);
    * ``-speed_change_penalty`` for every non-hold command.

    Args:
        nmac_penalty: Penalty inside the NMAC distance (>= 0).
        conflict_radius_m: Outer radius of the proximity ramp (> 100 m).
        conflict_penalty: Penalty at the inner edge of the ramp (>= 0).
        speed_change_penalty: Penalty per speed change (>= 0).
    """

    nmac_penalty: float = 1.0
    conflict_radius_m: float = 300.0
    conflict_penalty: float = 0.1
    speed_change_penalty: float = 0.001

    def __post_init__(self) -> None:
        for name in ("nmac_penalty", "conflict_penalty", "speed_change_penalty"):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if not math.isfinite(self.conflict_radius_m) or self.conflict_radius_m <= NMAC_DISTANCE_M:
            raise ValueError(
                f"conflict_radius_m must be a finite number > {NMAC_DISTANCE_M}, "
                f"got {self.conflict_radius_m!r}"
            )

    def __call__(self, nearest_separation_m: torch.Tensor, speed_change: torch.Tensor,
                 acted: torch.Tensor) -> torch.Tensor:
        d = nearest_separation_m
        ramp = ((self.conflict_radius_m - d) / (self.conflict_radius_m - NMAC_DISTANCE_M)).clamp(0, 1)
        proximity = torch.where(d < NMAC_DISTANCE_M, -self.nmac_penalty, -self.conflict_penalty * ramp)
        reward = proximity - self.speed_change_penalty * speed_change.abs()
        return torch.where(acted, reward, torch.zeros_like(reward))
