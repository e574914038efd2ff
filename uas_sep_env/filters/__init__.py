"""GNSS degradation, worst-case state estimation and runtime safety filters.

One implementation of the seed paper's math as pure, batched torch functions over
observation rows ``(..., N, F)`` (CPU or CUDA, no Python loop over aircraft or pairs):

* :mod:`~uas_sep_env.filters.degradation` -- ``o = (1 - R) s + R xi``: adversarial
  (``"deterministic"``), R-contamination (``"probabilistic"``) and benign ``"uniform"``;
* :mod:`~uas_sep_env.filters.barrier` -- ``h = |r|^2 - D_safe^2 + alpha r.v_rel``;
* :mod:`~uas_sep_env.filters.worst_case` -- ``s* = argmin_{U(o, R_max)} h``, solvers
  ``"paper"`` (closed form) and ``"exact"``;
* :mod:`~uas_sep_env.filters.cbf` -- the DT-CBF action filter (Algorithm 1, all intruders);
* :mod:`~uas_sep_env.filters.safety_filter` -- standalone objects
  (:class:`GNSSDegrader`, :class:`WorstCaseObservationFilter`, :class:`CBFSafetyFilter`);
* :mod:`~uas_sep_env.filters.transforms` -- TorchRL transforms
  (:class:`GNSSDegradationTransform`, :class:`ObservationFilterTransform`,
  :class:`CBFActionFilterTransform`), imported lazily so that this package does not import
  TorchRL.

The Gymnasium wrappers are in :mod:`uas_sep_env.wrappers`.
"""

from __future__ import annotations

from typing import Any

from .barrier import barrier, barrier_xy, heading_vector, observation_barrier, relative_velocity
from .cbf import (
    CBFDecision,
    cbf_assessment,
    cbf_filter,
    cbf_slack,
    predicted_barrier,
    select_action,
)
from .degradation import (
    ADVERSARIES,
    MODELS,
    adversarial_observation,
    contaminated_observation,
    degradation_margins,
    degrade_observation,
    uniform_observation,
)
from .pairs import PairList, read_pairs, write_pairs
from .safety_filter import CBFReport, CBFSafetyFilter, GNSSDegrader, WorstCaseObservationFilter
from .worst_case import (
    SOLVERS,
    PairWorstCase,
    WorstCaseState,
    filter_margins,
    pairwise_worst_case,
    worst_case_observation,
    worst_case_state,
)

__all__ = [
    "ADVERSARIES", "MODELS", "SOLVERS",
    "barrier", "barrier_xy", "heading_vector", "observation_barrier", "relative_velocity",
    "adversarial_observation", "contaminated_observation", "uniform_observation",
    "degrade_observation", "degradation_margins",
    "PairList", "read_pairs", "write_pairs",
    "PairWorstCase", "WorstCaseState", "pairwise_worst_case", "worst_case_state",
    "worst_case_observation", "filter_margins",
    "CBFDecision", "cbf_assessment", "cbf_filter", "cbf_slack", "predicted_barrier", "select_action",
    "CBFReport", "CBFSafetyFilter", "GNSSDegrader", "WorstCaseObservationFilter",
    "GNSSDegradationTransform", "ObservationFilterTransform", "CBFActionFilterTransform",
    "cbf_rates",
]

_TRANSFORMS = ("GNSSDegradationTransform", "ObservationFilterTransform",
               "CBFActionFilterTransform", "cbf_rates")


def __getattr__(name: str) -> Any:  # lazy: importing the math must not import torchrl
    if name in _TRANSFORMS:
        from . import transforms

        return getattr(transforms, name)
    raise AttributeError(f"module 'uas_sep_env.filters' has no attribute {name!r}")
