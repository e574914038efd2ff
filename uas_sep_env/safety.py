"""Safety truth: NMAC events counted once per encounter, per-pair minimum separation.

Separations are sampled at the 1 s step (as BlueSky-style discrete-time simulators do); a
pass that dips below 100 m only between two samples is not counted.
"""

from __future__ import annotations

import torch

from uas_sep_env.constants import NMAC_DISTANCE_M

__all__ = ["SafetyTracker"]


class SafetyTracker:
    """Per-pair safety state of a batch of episodes.

    An **NMAC** is counted when an active pair *enters* separation below
    :data:`~uas_sep_env.constants.NMAC_DISTANCE_M`; staying inside counts nothing more.
    An **encounter** is a pair that was ever within ``encounter_range_m`` (the sensing
    range) of each other; its minimum separation is the least true distance over the
    episode. ``mean_min_separation_m`` averages that over the episode's encounters.

    Attributes (``B`` episodes, ``N`` flight slots):
        in_nmac: ``(B, N, N)`` bool, pair currently closer than the NMAC distance.
        min_separation_m: ``(B, N, N)`` least separation so far (``inf`` if never both active).
        nmac_count: ``(B,)`` NMACs so far this episode.
        nmac_per_aircraft: ``(B, N)`` NMACs each aircraft was part of.
    """

    def __init__(self, batch: int, n: int, encounter_range_m: float,
                 device: torch.device, dtype: torch.dtype) -> None:
        self.encounter_range_m = encounter_range_m
        self.in_nmac = torch.zeros(batch, n, n, dtype=torch.bool, device=device)
        self.min_separation_m = torch.full((batch, n, n), float("inf"), dtype=dtype, device=device)
        self.nmac_count = torch.zeros(batch, dtype=torch.long, device=device)
        self.nmac_per_aircraft = torch.zeros(batch, n, dtype=torch.long, device=device)

    def reset(self, rows: torch.Tensor) -> None:
        """Clear the episodes selected by the ``(B,)`` bool mask ``rows``."""
        self.in_nmac[rows] = False
        self.min_separation_m[rows] = float("inf")
        self.nmac_count[rows] = 0
        self.nmac_per_aircraft[rows] = 0

    def update(self, separation_m: torch.Tensor) -> torch.Tensor:
        """Fold in one step's ``(B, N, N)`` active-pair separations (``inf`` for inactive pairs).

        Returns:
            ``(B, N, N)`` bool, symmetric: pairs whose NMAC began this step.
        """
        inside = separation_m < NMAC_DISTANCE_M
        new_events = inside & ~self.in_nmac
        self.in_nmac = inside
        torch.minimum(self.min_separation_m, separation_m, out=self.min_separation_m)
        per_aircraft = new_events.sum(-1)
        self.nmac_per_aircraft += per_aircraft
        self.nmac_count += per_aircraft.sum(-1) // 2
        return new_events

    def mean_min_separation_m(self) -> torch.Tensor:
        """``(B,)`` mean over encounters of their minimum separation; NaN with no encounter."""
        encountered = self.min_separation_m < self.encounter_range_m
        total = torch.where(encountered, self.min_separation_m, 0.0).sum((-2, -1))
        return total / encountered.sum((-2, -1))
