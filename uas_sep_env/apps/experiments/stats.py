"""The sweep statistics, defined in :mod:`uas_sep_env.apps.evaluation.stats` (the evaluation
layer's, which the leaderboard and the studies share); re-exported here for the studies and
reports of this package."""

from __future__ import annotations

from uas_sep_env.apps.evaluation.stats import (
    Estimate,
    PairedDifference,
    PairedRatio,
    by_episode,
    estimate,
    finite_values,
    mean_ci,
    mean_over,
    nmac_by_episode,
    paired_difference,
    paired_ratio,
    student_t_quantile,
)

__all__ = ["Estimate", "PairedDifference", "PairedRatio", "estimate", "paired_difference", "paired_ratio",
           "student_t_quantile",
           "by_episode", "mean_over", "finite_values", "mean_ci", "nmac_by_episode"]
