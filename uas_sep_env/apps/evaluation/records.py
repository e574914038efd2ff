"""One episode's outcome: :class:`EpisodeRecord` (the row of every evaluation and sweep)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

__all__ = ["EpisodeRecord", "METRICS"]


@dataclass(frozen=True)
class EpisodeRecord:
    """Outcome of one evaluation episode.

    Attributes:
        seed: The traffic seed.
        nmac_count: NMACs (pairs entering < 100 m, once per encounter).
        mean_min_separation_m: Mean over encounters of the pair's minimum separation (NaN if none).
        flights_completed, flights_total: Arrived flights / flights of the episode.
        completed_fraction: ``flights_completed / flights_total``.
        mean_flight_time_s, mean_delay_s: Over completed flights; delay is flight time minus
            the time at cruise speed along the same route.
        mean_delay_fraction: Mean of delay / nominal flight time.
        speed_changes: Non-hold commands applied.
        episode_cost: Sum of every aircraft's safety cost (:mod:`uas_sep_env.cost`; the NMAC
            count under the default cost).
        decisions: Aircraft-decisions taken (active aircraft x steps).
        override_rate: Fraction of decisions an action filter changed (NaN without one).
        infeasible_rate: Fraction of decisions where no action met the CBF constraint (NaN
            without one).
        truncated: The episode hit the time limit before every flight arrived.
        time_s: Episode length.
    """

    seed: int
    nmac_count: int
    mean_min_separation_m: float
    flights_completed: int
    flights_total: int
    completed_fraction: float
    mean_flight_time_s: float
    mean_delay_s: float
    mean_delay_fraction: float
    speed_changes: int
    episode_cost: float
    decisions: int
    override_rate: float
    infeasible_rate: float
    truncated: bool
    time_s: float

    @classmethod
    def from_stats(
        cls,
        seed: int,
        stats: Mapping[str, Any],
        decisions: int,
        overrides: int | None = None,
        infeasible: int | None = None,
        truncated: bool = False,
    ) -> EpisodeRecord:
        """The record of one finished episode.

        Args:
            seed: The episode's traffic seed.
            stats: One row of :meth:`~uas_sep_env.simulator.core.BatchedAirspace.episode_stats`
                (numbers or 0-d tensors) read at the step the episode ended.
            decisions: Active-aircraft decisions of the episode.
            overrides, infeasible: CBF override / infeasible decision counts (``None``
                without an action filter: the rates are then NaN).
            truncated: The episode hit the time limit.
        """
        total = int(stats["flights_total"])
        completed = int(stats["flights_completed"])
        return cls(
            seed=int(seed),
            nmac_count=int(stats["nmac_count"]),
            mean_min_separation_m=float(stats["mean_min_separation_m"]),
            flights_completed=completed,
            flights_total=total,
            completed_fraction=completed / total,
            mean_flight_time_s=float(stats["mean_flight_time_s"]),
            mean_delay_s=float(stats["mean_delay_s"]),
            mean_delay_fraction=float(stats["mean_delay_fraction"]),
            speed_changes=int(stats["speed_changes"]),
            episode_cost=float(stats.get("episode_cost", math.nan)),
            decisions=int(decisions),
            override_rate=overrides / max(decisions, 1) if overrides is not None else math.nan,
            infeasible_rate=infeasible / max(decisions, 1) if infeasible is not None else math.nan,
            truncated=bool(truncated),
            time_s=float(stats["time_s"]),
        )


METRICS: tuple[str, ...] = (
    "nmac_count",
    "mean_min_separation_m",
    "completed_fraction",
    "mean_flight_time_s",
    "mean_delay_s",
    "mean_delay_fraction",
    "speed_changes",
    "episode_cost",
    "override_rate",
    "infeasible_rate",
)
"""Per-episode metrics summarised (mean and standard error) by :class:`EvaluationResult`."""
