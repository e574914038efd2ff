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

from typing import Any

import gymnasium as gym
import torch

from uas_sep_env.adapters.scaling import VectorScaleObservation as ScaleObservation
from uas_sep_env.stages.registry import make_filter, make_threat
from uas_sep_env.stages.vector import VectorStageWrapper

from .safety_gymnasium import VectorSafetyGymnasiumStep as SafetyGymnasiumStep

__all__ = ["GNSSDegradation", "ObservationFilter", "CBFActionFilter", "PredictiveActionFilter",
           "RightOfWayActionFilter", "VectorStageWrapper", "ScaleObservation", "SafetyGymnasiumStep"]

class GNSSDegradation(VectorStageWrapper):
    """Vector twin of :class:`uas_sep_env.wrappers.GNSSDegradation` (same arguments)."""

    def __init__(self, envs: gym.vector.VectorEnv, R: float | torch.Tensor, *, model: str = "adversarial",
                 **params: Any) -> None:
        super().__init__(envs, make_threat(model, R, **params))

class ObservationFilter(VectorStageWrapper):
    """Vector twin of :class:`uas_sep_env.wrappers.ObservationFilter`."""

    def __init__(self, envs: gym.vector.VectorEnv, R_max: float | torch.Tensor, **params: Any) -> None:
        super().__init__(envs, make_filter("observation", R_max, **params))

class CBFActionFilter(VectorStageWrapper):
    """Vector twin of :class:`uas_sep_env.wrappers.CBFActionFilter`; reports ``info['cbf']`` batched."""

    def __init__(self, envs: gym.vector.VectorEnv, R_max: float | torch.Tensor, **params: Any) -> None:
        super().__init__(envs, make_filter("action", R_max, **params))

class PredictiveActionFilter(VectorStageWrapper):
    """Vector twin of :class:`uas_sep_env.wrappers.PredictiveActionFilter`; reports ``info['predictive']`` batched."""

    def __init__(self, envs: gym.vector.VectorEnv, R_max: float | torch.Tensor, **params: Any) -> None:
        super().__init__(envs, make_filter("predictive", R_max, **params))

class RightOfWayActionFilter(VectorStageWrapper):
    """Vector twin of :class:`uas_sep_env.wrappers.RightOfWayActionFilter`; reports
    ``info['predictive_row']`` batched."""

    def __init__(self, envs: gym.vector.VectorEnv, R_max: float | torch.Tensor, **params: Any) -> None:
        super().__init__(envs, make_filter("predictive_row", R_max, **params))

