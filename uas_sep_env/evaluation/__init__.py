"""Evaluation API: run any policy under any transform stack on seeded episodes."""

from __future__ import annotations

from uas_sep_env.evaluation.evaluate import METRICS, EpisodeRecord, EvaluationResult, evaluate

__all__ = ["METRICS", "EpisodeRecord", "EvaluationResult", "evaluate"]
