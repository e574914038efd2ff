"""Gymnasium *vector* wrappers for ``gym.make_vec("UASSep-v0", num_envs, vectorization_mode=
"vector_entry_point")``: the same stages, the same keyword arguments as
:mod:`uas_sep_env.wrappers`, on every sub-env at once.

Example:
    >>> import gymnasium as gym
    >>> import uas_sep_env
    >>> from uas_sep_env.wrappers.vector import GNSSDegradation, ObservationFilter
    >>> envs = gym.make_vec("UASSep-v0", num_envs=4, vectorization_mode="vector_entry_point")
    >>> envs = ObservationFilter(GNSSDegradation(envs, R=0.5), R_max=0.7)
    >>> obs, info = envs.reset(seed=0)
    >>> obs["observation"].shape
    (4, 65, 44)

Sub-env ``i`` equals a single ``UASSep-v0`` reset with seed ``seed + i`` under the same stack.
"""

from __future__ import annotations

from uas_sep_env.scaling import VectorScaleObservation as ScaleObservation
from uas_sep_env.stages.named import filter_adapter, threat_adapter
from uas_sep_env.stages.vector import VectorStageWrapper

from .safety_gymnasium import VectorSafetyGymnasiumStep as SafetyGymnasiumStep

__all__ = ["GNSSDegradation", "ObservationFilter", "CBFActionFilter", "PredictiveActionFilter",
           "RightOfWayActionFilter", "VectorStageWrapper", "ScaleObservation", "SafetyGymnasiumStep"]

GNSSDegradation = threat_adapter(VectorStageWrapper, "GNSSDegradation", __name__, True,
                                 "Vector twin of :class:`uas_sep_env.wrappers.GNSSDegradation` "
                                 "(same arguments).")
ObservationFilter = filter_adapter(VectorStageWrapper, "observation", "ObservationFilter", __name__,
                                   True, "Vector twin of :class:`uas_sep_env.wrappers.ObservationFilter`.")
CBFActionFilter = filter_adapter(VectorStageWrapper, "action", "CBFActionFilter", __name__, True,
                                 "Vector twin of :class:`uas_sep_env.wrappers.CBFActionFilter`; "
                                 "reports ``info['cbf']`` batched.")
PredictiveActionFilter = filter_adapter(VectorStageWrapper, "predictive", "PredictiveActionFilter", __name__, True,
                                        "Vector twin of :class:`uas_sep_env.wrappers.PredictiveActionFilter`; "
                                        "reports ``info['predictive']`` batched.")
RightOfWayActionFilter = filter_adapter(VectorStageWrapper, "predictive_row", "RightOfWayActionFilter", __name__,
                                        True, "Vector twin of :class:`uas_sep_env.wrappers.RightOfWayActionFilter`; "
                                              "reports ``info['predictive_row']`` batched.")
