"""What both SB3 adapters' ``VecEnv`` classes share (:class:`uas_sep_env.adapters.sb3.SB3VecEnv`, one SB3
env per batch row; :class:`uas_sep_env.adapters.sb3_agents.AgentVecEnv`, one per flight slot): the
``step_async`` / ``step_wait`` hand-over of the actions, index checks, and the attribute and
wrapper queries answered by the one Gymnasium vector stack (``self.venv``) every sub-env
shares."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from uas_sep_env.adapters.vector_layers import nearest_layer, vector_layers

try:
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices
except ImportError as error:  # pragma: no cover - depends on the installation
    raise ImportError("uas_sep_env's SB3 adapters need Stable-Baselines3: pip install 'uas-sep-env[sb3]'") from error

__all__ = ["BatchedVecEnv"]


class BatchedVecEnv(VecEnv):
    """An SB3 ``VecEnv`` whose sub-envs are parts of one batched vector env ``self.venv``
    (subclasses set it, and ``_actions = None`` and ``_was_reset``, which their ``reset`` sets,
    and take the actions in ``step_wait`` with :meth:`_pending_actions`)."""

    venv: gym.vector.VectorEnv
    _actions: np.ndarray | None
    _was_reset: bool

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def _pending_actions(self) -> np.ndarray:
        """The actions of the last ``step_async`` (taken once)."""
        if not self._was_reset:
            raise gym.error.ResetNeeded("call reset() before step()")
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        actions, self._actions = np.asarray(self._actions), None
        return actions

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        out = [int(i) for i in self._get_indices(indices)]
        for i in out:
            if not 0 <= i < self.num_envs:
                raise ValueError(f"indices must be in [0, {self.num_envs}), got {i}")
        return out

    def _all(self, indices: VecEnvIndices, what: str) -> list[int]:
        out = self._indices(indices)
        if sorted(out) != list(range(self.num_envs)):
            raise ValueError(f"{what} acts on the batched env that all sub-envs share: indices must "
                             f"be None or every sub-env, got {out}")
        return out

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set on the nearest layer of the vector stack that has the attribute (else the
        outermost); every sub-env shares it, so ``indices`` must select them all."""
        self._all(indices, "set_attr")
        layer = nearest_layer(self.venv, attr_name)
        setattr(self.venv if layer is None else layer, attr_name, value)

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        """Whether a layer of the vector stack is a ``wrapper_class``; true for SB3's ``Monitor``,
        whose episode infos these classes write."""
        wrapped = (isinstance(wrapper_class, type) and issubclass(wrapper_class, Monitor)) or any(
            isinstance(layer, wrapper_class) for layer in vector_layers(self.venv))
        return [wrapped for _ in self._indices(indices)]
