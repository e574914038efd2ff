"""Standalone GNSS degradation and safety filter objects, usable with no environment.

They are the stages of :mod:`uas_sep_env.stages` (the one definition every adapter uses),
called on bare observation rows ``(..., N, F)`` (NumPy arrays or torch tensors, any float
dtype, CPU or CUDA; results of the same kind):

* :func:`GNSSDegrader` -- a threat model by name: ``GNSSDegrader(R, model=...).degrade(obs)``;
* :class:`WorstCaseObservationFilter` -- ``filter(observation) -> o*`` (the observation
  filter: hand the policy the worst-case state);
* :class:`CBFSafetyFilter` -- ``filter(observation, nominal_action) -> (action, report)``
  (Algorithm 1; actions are the environment's codes 0, 1, 2 = decelerate, hold, accelerate).

Any library's agent can call them::

    >>> import numpy as np
    >>> from uas_sep_env.filters import CBFSafetyFilter
    >>> cbf = CBFSafetyFilter(R_max=0.5)
    >>> observation = np.zeros((3, cbf.layout.size), dtype=np.float32)  # 3 slots, none flying
    >>> action, report = cbf.filter(observation, np.ones(3, dtype=np.int64))
    >>> action.tolist(), report.overridden.tolist()
    ([1, 1, 1], [False, False, False])

The layout defaults to the environment's (8 intruder slots); pass ``layout`` for others.
The mask of flying aircraft is inferred from a non-zero own speed unless ``active`` is given
(rows of aircraft not flying must be zeros, as the environments guarantee). Inputs are
validated: the shape, finite entries, validity flags exactly 0 or 1.
"""

from __future__ import annotations

from typing import Any

from uas_sep_env.stages import ActionReport, CBFSafetyFilter, ObservationStage, WorstCaseObservationFilter
from uas_sep_env.stages.registry import make_threat

__all__ = ["GNSSDegrader", "WorstCaseObservationFilter", "CBFSafetyFilter", "ActionReport",
           "CBFReport"]

CBFReport = ActionReport
"""The report of :meth:`CBFSafetyFilter.filter` (an :class:`~uas_sep_env.stages.ActionReport`;
``report.min_barrier`` holds the lowest worst-case barrier per aircraft)."""


def GNSSDegrader(R: Any, *, model: str = "adversarial", **params: Any) -> ObservationStage:  # noqa: N802
    """A threat model by name (a stage of :mod:`uas_sep_env.stages.threats`):
    ``GNSSDegrader(0.5, model="uniform", seed=1).degrade(observation)``.

    Args:
        R: Intensity in [0, 1], number or per-row tensor.
        model: A registered threat model (``"adversarial"``, ``"contamination"``,
            ``"uniform"``, ...; ``"deterministic"`` / ``"probabilistic"`` are deprecated
            names of the first two).
        **params: The model's keyword arguments (``bounds``, ``adversary``, ``alpha_s``,
            ``layout``, ``seed``, ...).
    """
    return make_threat(model, R, **params)
