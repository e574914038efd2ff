"""GNSS degradation, worst-case state estimation and runtime safety filters.

One implementation of the seed paper's math as pure, batched torch functions over
observation rows ``(..., N, F)`` (CPU or CUDA, no Python loop over aircraft or pairs), in
modules with one job each -- :mod:`~.degradation` (``o = (1 - R) s + R xi``),
:mod:`~.barrier` (``h = |r|^2 - D_safe^2 + alpha r.v_rel``), :mod:`~.worst_case`
(``s* = argmin_{U(o, R_max)} h``, solvers ``"paper"`` and ``"exact"``), :mod:`~.cbf` (the
DT-CBF action filter, Algorithm 1), :mod:`~.pairs` and :mod:`~.params` (plumbing) -- and the
user-facing objects built on it, defined with the stages (:mod:`uas_sep_env.stages.standalone`,
:mod:`uas_sep_env.stages.transforms`) and re-exported here under their documented names:

* standalone, usable with no environment: :func:`GNSSDegrader` (a threat model by name),
  :class:`WorstCaseObservationFilter`, :class:`CBFSafetyFilter`;
* TorchRL transforms: :class:`GNSSDegradationTransform`, :class:`ObservationFilterTransform`,
  :class:`CBFActionFilterTransform`, :class:`PredictiveFilterTransform`,
  :class:`RightOfWayFilterTransform`, and :func:`cbf_rates` (imported lazily, so this package
  does not import TorchRL);
* the predictive filter's math in :mod:`uas_sep_env.filters.predictive` (its stages are
  :class:`uas_sep_env.stages.PredictiveSafetyFilter` and ``RightOfWayPredictiveFilter``).

The Gymnasium wrappers are in :mod:`uas_sep_env.wrappers`. Internals (pair lists, segment
reductions, per-row parameter plumbing) stay importable from their modules.
"""

from __future__ import annotations

from typing import Any

from .barrier import barrier, observation_barrier
from .cbf import cbf_filter
from .degradation import ADVERSARIES, adversarial_observation
from .worst_case import SOLVERS, worst_case_observation, worst_case_state

__all__ = [
    "GNSSDegrader", "WorstCaseObservationFilter", "CBFSafetyFilter", "ActionReport",
    "GNSSDegradationTransform", "ObservationFilterTransform", "CBFActionFilterTransform",
    "PredictiveFilterTransform", "RightOfWayFilterTransform", "cbf_rates", "barrier", "observation_barrier",
    "worst_case_state", "worst_case_observation",
    "adversarial_observation", "cbf_filter", "SOLVERS", "ADVERSARIES",
]

_STANDALONE = ("GNSSDegrader", "WorstCaseObservationFilter", "CBFSafetyFilter", "ActionReport")
_TRANSFORMS = ("GNSSDegradationTransform", "ObservationFilterTransform", "CBFActionFilterTransform",
               "PredictiveFilterTransform", "RightOfWayFilterTransform", "cbf_rates")


def __getattr__(name: str) -> Any:  # lazy: the math must not import the stages or torchrl
    if name in _STANDALONE:
        from uas_sep_env.stages import standalone

        return getattr(standalone, name)
    if name in _TRANSFORMS:
        from uas_sep_env.stages import transforms

        return getattr(transforms, name)
    raise AttributeError(f"module 'uas_sep_env.filters' has no attribute {name!r}")
