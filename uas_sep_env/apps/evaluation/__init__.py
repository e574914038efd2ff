"""Evaluation API: run any policy under any stage stack on seeded episodes."""

from __future__ import annotations

from uas_sep_env.apps.evaluation.evaluate import EvaluationResult, evaluate
from uas_sep_env.apps.evaluation.records import METRICS, EpisodeRecord
from uas_sep_env.apps.evaluation.runner import RunStats, run_episodes

__all__ = ["METRICS", "EpisodeRecord", "EvaluationResult", "evaluate", "run_episodes", "RunStats"]
