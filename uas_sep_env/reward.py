"""Per-aircraft rewards. The env takes any :class:`RewardFunction`; the default is D2MAV-A-like."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import torch

from uas_sep_env.constants import CRUISE_SPEED_MPS, NMAC_DISTANCE_M

__all__ = ["RewardFunction", "SeparationReward", "StepOutcome", "check_per_aircraft_function"]


@dataclass(frozen=True)
class StepOutcome:
    """What a reward function may read about one step; every field is ``(B, N)``.

    Attributes:
        nearest_separation_m: True distance to the nearest other flying aircraft after the
            step (``inf`` when alone or no longer flying).
        speed_change: The command just applied, in {-1, 0, +1} (0 for aircraft not flying).
        acted: Aircraft that were flying at the start of the step (the ones rewarded).
        speed_mps: Ground speed after the step.
        nmac_started: The aircraft is in an NMAC that began this step (the metric's event:
            each encounter once).
        arrived: The aircraft reached its destination this step.
        nmac_started_count: How many NMACs of the aircraft began this step (long; ``None``
            means ``nmac_started`` as 0/1).
    """

    nearest_separation_m: torch.Tensor
    speed_change: torch.Tensor
    acted: torch.Tensor
    speed_mps: torch.Tensor
    nmac_started: torch.Tensor
    arrived: torch.Tensor
    nmac_started_count: torch.Tensor | None = None

    @property
    def nmac_count(self) -> torch.Tensor:
        """``(B, N)`` long NMACs of each aircraft that began this step."""
        return self.nmac_started.long() if self.nmac_started_count is None else self.nmac_started_count

    @classmethod
    def empty(cls, batch: int, n: int, device: torch.device | str = "cpu",
              dtype: torch.dtype = torch.float32) -> StepOutcome:
        """A quiet step of ``batch x n`` flying aircraft (used to check reward/cost functions)."""
        zeros = torch.zeros(batch, n, dtype=dtype, device=device)
        no = torch.zeros(batch, n, dtype=torch.bool, device=device)
        return cls(nearest_separation_m=torch.full_like(zeros, float("inf")), speed_change=zeros,
                   acted=~no, speed_mps=zeros + CRUISE_SPEED_MPS, nmac_started=no, arrived=no,
                   nmac_started_count=torch.zeros(batch, n, dtype=torch.long, device=device))


class RewardFunction(Protocol):
    """Maps one step's :class:`StepOutcome` to ``(B, N)`` per-aircraft rewards, zero where
    not ``acted``."""

    def __call__(self, outcome: StepOutcome) -> torch.Tensor: ...


@dataclass(frozen=True)
class SeparationReward:
    """D2MAV-A-style reward (Brittain & Wei): for an aircraft at nearest separation ``d``,

    * ``-nmac_penalty`` if ``d < 100 m`` (every second inside);
    * ``-conflict_penalty * (conflict_radius_m - d) / (conflict_radius_m - 100)`` if
      ``100 <= d < conflict_radius_m`` (a proximity ramp from ``-conflict_penalty`` to 0);
    * ``-speed_change_penalty`` for every non-hold command;
    * ``-nmac_entry_penalty`` once when an NMAC begins (aligns the return with the NMAC
      metric, which counts each encounter once; 0 by default);
    * ``-slow_flight_weight * max(0, 20 - v) / 20`` per second below cruise speed (an
      incentive against delay; 0 by default);
    * ``-fast_flight_weight * max(0, v - 20) / 20`` per second above cruise speed (a "home"
      speed to return to after a manoeuvre; 0 by default).

    The speed terms apply while flying (not on the arrival step): without them nothing in
    the discounted return ties an aircraft to its schedule, since its arrival lies hundreds
    of seconds ahead.

    Args:
        nmac_penalty: Penalty per second inside the NMAC distance (>= 0).
        conflict_radius_m: Outer radius of the proximity ramp (> 100 m).
        conflict_penalty: Penalty at the inner edge of the ramp (>= 0).
        speed_change_penalty: Penalty per speed change (>= 0).
        nmac_entry_penalty: One-off penalty when an NMAC begins (>= 0).
        slow_flight_weight: Weight of the below-cruise penalty (>= 0).
        fast_flight_weight: Weight of the above-cruise penalty (>= 0).
    """

    nmac_penalty: float = 1.0
    conflict_radius_m: float = 300.0
    conflict_penalty: float = 0.1
    speed_change_penalty: float = 0.001
    nmac_entry_penalty: float = 0.0
    slow_flight_weight: float = 0.0
    fast_flight_weight: float = 0.0

    def __post_init__(self) -> None:
        for name in ("nmac_penalty", "conflict_penalty", "speed_change_penalty",
                     "nmac_entry_penalty", "slow_flight_weight", "fast_flight_weight"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise TypeError(f"{name} must be a number, got {value!r}")
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if not math.isfinite(self.conflict_radius_m) or self.conflict_radius_m <= NMAC_DISTANCE_M:
            raise ValueError(
                f"conflict_radius_m must be a finite number > {NMAC_DISTANCE_M}, "
                f"got {self.conflict_radius_m!r}"
            )

    def __call__(self, outcome: StepOutcome) -> torch.Tensor:
        d = outcome.nearest_separation_m
        ramp = ((self.conflict_radius_m - d) / (self.conflict_radius_m - NMAC_DISTANCE_M)).clamp(0, 1)
        proximity = torch.where(d < NMAC_DISTANCE_M, -self.nmac_penalty, -self.conflict_penalty * ramp)
        reward = proximity - self.speed_change_penalty * outcome.speed_change.abs()
        if self.nmac_entry_penalty:
            reward = reward - self.nmac_entry_penalty * outcome.nmac_started.to(reward.dtype)
        if self.slow_flight_weight or self.fast_flight_weight:
            offset = (outcome.speed_mps - CRUISE_SPEED_MPS) / CRUISE_SPEED_MPS
            off_cruise = (self.slow_flight_weight * (-offset).clamp(min=0)
                          + self.fast_flight_weight * offset.clamp(min=0))
            reward = reward - torch.where(outcome.arrived, 0.0, off_cruise)
        return torch.where(outcome.acted, reward, 0.0)


def check_per_aircraft_function(fn: object, name: str, batch: int, n: int,
                                device: torch.device | str = "cpu",
                                dtype: torch.dtype = torch.float32) -> None:
    """Check at construction that ``fn`` (a reward or cost function) maps a
    :class:`StepOutcome` to a finite floating ``(batch, n)`` tensor, so a bad function fails
    when the env is built rather than at its first step.

    Raises:
        TypeError: not callable, or it does not return a floating tensor.
        ValueError: wrong shape, or non-finite values on a quiet step.
    """
    if not callable(fn):
        raise TypeError(f"{name} must be callable on a StepOutcome, got {type(fn).__name__}")
    try:
        out = fn(StepOutcome.empty(batch, n, device, dtype))
    except Exception as exc:  # noqa: BLE001 - re-raised with the parameter named
        raise TypeError(f"{name} failed on a quiet StepOutcome of shape ({batch}, {n}): {exc!r}") from exc
    if not isinstance(out, torch.Tensor) or not out.dtype.is_floating_point:
        raise TypeError(f"{name} must return a floating torch.Tensor, got {type(out).__name__}"
                        + (f" of dtype {out.dtype}" if isinstance(out, torch.Tensor) else ""))
    if tuple(out.shape) != (batch, n):
        raise ValueError(f"{name} must return shape ({batch}, {n}) (one value per aircraft), "
                         f"got {tuple(out.shape)}")
    if not bool(torch.isfinite(out).all()):
        raise ValueError(f"{name} returned non-finite values on a quiet step")
