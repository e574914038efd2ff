"""Stages: threat models and safety filters, each defined once and applied everywhere.

* :mod:`~uas_sep_env.stages.base` -- :class:`Stage`, :class:`ObservationStage`,
  :class:`ActionStage` (the contract);
* :mod:`~uas_sep_env.stages.context` -- :class:`StageContext` (what a stage reads);
* :mod:`~uas_sep_env.stages.registry` -- names -> stages (:func:`register_stage`,
  :func:`make_threat`, :func:`make_filter`);
* :mod:`~uas_sep_env.stages.threats` / :mod:`~uas_sep_env.stages.safety` -- the built-ins;
* adapters: :class:`uas_sep_env.stages.gym.StageWrapper` (Gymnasium),
  :class:`uas_sep_env.stages.vector.VectorStageWrapper` (Gymnasium vector envs),
  :class:`uas_sep_env.stages.torchrl.StageTransform` (TorchRL), imported lazily;
* :mod:`~uas_sep_env.stages.plan` -- :class:`StagePlan`, a stack given to the simulator
  (``BatchedAirspace(..., stages=...)``, the envs' ``stages=``).

See ``docs/stages.md`` for how to add a threat model in one file.
"""

from __future__ import annotations

from typing import Any

from .base import ActionDecision, ActionReport, ActionStage, Assessment, Margins, ObservationStage, Stage
from .context import REMOTE_ID_FIELDS, StageContext, Truth
from .registry import (
    ROLES,
    StageEntry,
    make_filter,
    make_threat,
    register_stage,
    registered_stages,
    stage_class,
    stage_names,
)
from .safety import (
    CBFSafetyFilter,
    CertifiedSafetyFilter,
    PredictiveSafetyFilter,
    RightOfWayPredictiveFilter,
    WorstCaseObservationFilter,
)
from .threats import AdversarialDegradation, ContaminationDegradation, UniformDegradation

__all__ = [
    "Stage", "ObservationStage", "ActionStage", "Assessment", "ActionDecision", "ActionReport",
    "Margins", "StageContext", "Truth", "REMOTE_ID_FIELDS", "ROLES", "StageEntry",
    "register_stage", "registered_stages", "stage_class", "stage_names", "make_threat",
    "make_filter", "AdversarialDegradation", "ContaminationDegradation", "UniformDegradation",
    "WorstCaseObservationFilter", "CBFSafetyFilter", "PredictiveSafetyFilter", "RightOfWayPredictiveFilter",
    "CertifiedSafetyFilter", "StageWrapper", "VectorStageWrapper",
    "StageTransform", "StagePlan",
]

_LAZY = {"StageWrapper": "gym", "VectorStageWrapper": "vector", "StageTransform": "torchrl", "StagePlan": "plan"}


def __getattr__(name: str) -> Any:  # adapters import gymnasium / torchrl lazily
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
