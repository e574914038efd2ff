"""Per-aircraft safety costs in the safe-RL convention (a cost beside the reward).

Constrained RL (PPO-Lagrangian, CPO, ...) keeps the expected episode cost under a limit.
The env takes any :class:`CostFunction` (``cost_fn``), a callable from the step's
:class:`~uas_sep_env.reward.StepOutcome` to ``(B, N)`` per-aircraft costs, zero for aircraft
that did not act. The default :class:`NMACCost` charges the metric's own event: an NMAC
that begins costs 1, shared equally by its two aircraft (0.5 each), so the team cost of a
step is the number of NMACs that began and an episode's team cost *is* its NMAC count.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import torch

from uas_sep_env.reward import StepOutcome

__all__ = ["CostFunction", "NMACCost"]


class CostFunction(Protocol):
    """Maps one step's :class:`StepOutcome` to ``(B, N)`` per-aircraft costs (>= 0), zero
    where not ``acted``."""

    def __call__(self, outcome: StepOutcome) -> torch.Tensor: ...


@dataclass(frozen=True)
class NMACCost:
    """Cost of an aircraft for one step:

    * ``nmac_cost / 2`` for every NMAC of the aircraft that began this step (a pair's NMAC
      costs ``nmac_cost`` in all);
    * optionally ``proximity_cost`` per second while the nearest other aircraft is closer
      than ``proximity_radius_m`` (a denser, earlier signal; off by default).

    Args:
        nmac_cost: Cost of one NMAC, shared by its two aircraft (>= 0; default 1).
        proximity_radius_m: Radius of the proximity cost (m, > 0), ``None`` to disable.
        proximity_cost: Cost per aircraft-second inside that radius (>= 0).
    """

    nmac_cost: float = 1.0
    proximity_radius_m: float | None = None
    proximity_cost: float = 0.0

    def __post_init__(self) -> None:
        for name in ("nmac_cost", "proximity_cost"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise TypeError(f"{name} must be a number, got {value!r}")
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        r = self.proximity_radius_m
        if r is not None:
            if isinstance(r, bool) or not isinstance(r, int | float):
                raise TypeError(f"proximity_radius_m must be a number or None, got {r!r}")
            if not math.isfinite(r) or r <= 0:
                raise ValueError(f"proximity_radius_m must be a finite number > 0, got {r!r}")
        elif self.proximity_cost:
            raise ValueError("proximity_cost needs a proximity_radius_m")

    @property
    def is_nmac_only(self) -> bool:
        """True when the cost counts NMAC starts only (team cost = NMAC count)."""
        return self.proximity_radius_m is None

    def __call__(self, outcome: StepOutcome) -> torch.Tensor:
        dtype = outcome.nearest_separation_m.dtype
        cost = outcome.nmac_count.to(dtype) * (0.5 * self.nmac_cost)
        if self.proximity_radius_m is not None and self.proximity_cost:
            inside = outcome.nearest_separation_m < self.proximity_radius_m
            cost = cost + self.proximity_cost * inside.to(dtype)
        return torch.where(outcome.acted, cost, 0.0)

