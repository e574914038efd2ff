"""Observation scaling for policies: physical units divided by a *frozen* per-column scale.

The environment stays in physical units (metres, m/s, radians) and normalisation belongs to
the policy. Libraries whose policies expect inputs of order one (Stable-Baselines3's MLPs,
TorchRL's ``MultiAgentMLP``, BenchMARL's models) can put one of these *outermost*, after
every stage (stages read physical units):

* :func:`scale_observation` -- the math, ``o / scale.vector(layout)`` (torch or NumPy);
* :class:`ScaleObservation` -- a Gymnasium wrapper of ``UASSep-v0`` (or a stage stack);
* :class:`VectorScaleObservation` -- its vector twin;
* :class:`ScaleObservationTransform` -- a TorchRL transform of ``("agents", "observation")``.

The divisors are an :class:`~uas_sep_env.agent_observation.ObservationScale` (default: fixed
constants -- positions by 750 m, speeds by 36 m/s, headings by pi, the distance to goal by
10 km), *not* ``layout.scale()``, which widens with every stage's margins and the scenario's
longest route: a policy trained under one stack or scenario reads the same numbers under any
other. Scaled values are not clipped; the spaces and specs carry the incoming bounds divided
by the scale (a degraded position beyond the sensing range reads beyond 1, and says so).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector.utils import batch_space

from uas_sep_env.agent_observation import ObservationScale
from uas_sep_env.layout import ObservationLayout

__all__ = ["scale_observation", "ScaleObservation", "VectorScaleObservation", "ScaleObservationTransform"]


def scale_observation(observation: Any, layout: ObservationLayout, scale: ObservationScale | None = None) -> Any:
    """``observation / scale.vector(layout)`` over the last axis (rows ``(..., F)``, world
    frame; ``scale`` default :class:`ObservationScale()`)."""
    scale = _divisors(layout, scale)
    if isinstance(observation, torch.Tensor):
        return observation / torch.as_tensor(scale, dtype=observation.dtype, device=observation.device)
    return (np.asarray(observation) / scale).astype(np.float32)


def _layout_of(env: Any) -> ObservationLayout:
    layout = None
    current = env
    while current is not None and layout is None:
        layout = getattr(current, "layout", None)
        current = getattr(current, "env", None)
    if not isinstance(layout, ObservationLayout):
        raise TypeError("the wrapped env must be UASSep-v0 or a stack of its wrappers (no `layout` found)")
    return layout


def _divisors(layout: ObservationLayout, scale: ObservationScale | None) -> np.ndarray:
    if scale is None:
        scale = ObservationScale()
    if not isinstance(scale, ObservationScale):
        raise TypeError(f"scale must be an ObservationScale or None, got {type(scale).__name__}")
    return scale.vector(layout)


def _scaled_space(space: spaces.Dict, divisors: np.ndarray) -> spaces.Dict:
    """The incoming ``(N, F)`` observation space's bounds divided by ``divisors`` ``(F,)``."""
    box = space["observation"]
    return spaces.Dict({"observation": spaces.Box((box.low / divisors).astype(np.float32),
                                                  (box.high / divisors).astype(np.float32), dtype=np.float32),
                        "active": space["active"]})


class ScaleObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """``UASSep-v0`` observations divided by a frozen scale (module docstring); put it last.

    Args:
        env: ``UASSep-v0`` or a stack of its wrappers.
        scale: The divisors (default :class:`ObservationScale()`, the package's fixed scale).
    """

    def __init__(self, env: gym.Env, scale: ObservationScale | None = None) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.ObservationWrapper.__init__(self, env)
        self.input_layout = _layout_of(env)
        self.scale = scale if scale is not None else ObservationScale()
        self._divisors = _divisors(self.input_layout, self.scale)
        self.observation_space = _scaled_space(env.observation_space, self._divisors)

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        return {**observation, "observation": (observation["observation"] / self._divisors).astype(np.float32)}


class VectorScaleObservation(gym.vector.VectorObservationWrapper):
    """The vector twin of :class:`ScaleObservation`."""

    def __init__(self, envs: gym.vector.VectorEnv, scale: ObservationScale | None = None) -> None:
        super().__init__(envs)
        self.input_layout = _layout_of(envs)
        self.scale = scale if scale is not None else ObservationScale()
        self._divisors = _divisors(self.input_layout, self.scale)
        self.single_observation_space = _scaled_space(envs.single_observation_space, self._divisors)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)

    def observations(self, observations: dict[str, Any]) -> dict[str, Any]:
        return {**observations, "observation": (observations["observation"] / self._divisors).astype(np.float32)}


def _transform_base() -> type:
    from torchrl.envs.transforms import ObservationTransform

    return ObservationTransform


class ScaleObservationTransform(_transform_base()):  # type: ignore[misc]
    """``("agents", "observation")`` scaled to ``[-1, 1]`` (module docstring); put it last.

    Args:
        layout: The layout whose scale is used; default: the incoming spec's bounds (the base
            env's, widened by the stage transforms before this one), so outputs lie in
            ``[-1, 1]``. Pass a fixed layout to keep one scale across settings (a policy
            trained under one threat, evaluated under another).
    """

    def __init__(self, layout: ObservationLayout | None = None) -> None:
        from uas_sep_env.keys import OBSERVATION_KEY

        super().__init__(in_keys=[OBSERVATION_KEY], out_keys=[OBSERVATION_KEY])
        self._layout = layout
        self._scale: torch.Tensor | None = None

    def _scale_for(self, like: torch.Tensor) -> torch.Tensor:
        if self._scale is None:
            raise RuntimeError("ScaleObservationTransform needs its spec (add it to a TransformedEnv)")
        return self._scale.to(device=like.device, dtype=like.dtype)

    def _apply_transform(self, observation: torch.Tensor) -> torch.Tensor:
        return observation / self._scale_for(observation)

    def _reset(self, tensordict: Any, tensordict_reset: Any) -> Any:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Any) -> Any:
        from torchrl.data import Bounded

        from uas_sep_env.keys import OBSERVATION_KEY

        spec = observation_spec[OBSERVATION_KEY]
        if self._layout is not None:
            scale = torch.as_tensor(self._layout.scale(), dtype=spec.dtype, device=spec.device)
        else:  # the incoming spec's larger absolute bound per column: stage margins included
            scale = torch.maximum(spec.space.low.abs(), spec.space.high.abs())
            scale = scale.reshape(-1, spec.shape[-1])[0]
        self._scale = torch.where(scale > 0, scale, torch.ones_like(scale))
        # The incoming bounds divided by the scale: [-1, 1] with the default scale, exact with
        # a fixed layout too (e.g. degradation margins beyond that layout's bounds).
        observation_spec[OBSERVATION_KEY] = Bounded(spec.space.low / self._scale, spec.space.high / self._scale,
                                                    shape=spec.shape, dtype=spec.dtype, device=spec.device)
        return observation_spec
