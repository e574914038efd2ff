"""Any stage as a Gymnasium *vector* wrapper of ``gym.make_vec("UASSep-v0", ...,
vectorization_mode="vector_entry_point")`` (the batched core behind a ``VectorEnv``).

``VectorStageWrapper(envs, stage)`` does for all sub-envs at once what
:class:`uas_sep_env.stages.gym.StageWrapper` does for one: sub-env ``i`` of a wrapped vector
env seeded ``s`` equals a single ``UASSep-v0`` seeded ``s + i`` under the same stage (tested).
Autoreset (``NEXT_STEP``) is honoured: a sub-env restarted by a step has its stage state
reset, and its ignored action is no decision. Info as for the single-env wrapper, batched:
``info["remote_id"][name]`` ``(num_envs, N)``, ``info[report_key]`` with ``(num_envs, N)``
arrays and ``decisions`` ``(num_envs,)``, and ``info[report_key + "_episode"]`` for the
sub-envs whose episode ended (masked with ``info["_" + report_key + "_episode"]``, the
vector-info convention). Directly on the vector env the wrapper hands its stage to the
simulator when it is built, as the single-env wrapper does (:mod:`uas_sep_env.stages._handover`).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector.utils import batch_space

from uas_sep_env.filters.pairs import check_finite_rows
from uas_sep_env.validation import check_action_codes

from ._env_context import env_context, find_airspace, to_tensor_dict
from ._handover import hand_over
from ._units import check_physical_bounds
from .base import ActionStage, ObservationStage, Stage, rate
from .context import StageContext
from .gym import dict_space

__all__ = ["VectorStageWrapper"]


def _vector_layout(envs: gym.vector.VectorEnv) -> tuple[Any, int]:
    layout = None
    env: Any = envs
    while env is not None:
        layout = getattr(env, "layout", None)
        if layout is not None:
            break
        env = getattr(env, "env", None)
    space = envs.single_observation_space
    if layout is None or not isinstance(space, gym.spaces.Dict) or "observation" not in space.spaces:
        raise TypeError("the wrapped vector env must be gym.make_vec('UASSep-v0', ..., "
                        "vectorization_mode='vector_entry_point') or a wrapper of it")
    box = space["observation"]
    check_physical_bounds(box.low, box.high, layout, "a vector stage wrapper")
    return layout, int(box.shape[0])


class VectorStageWrapper(gym.vector.VectorWrapper):
    """Apply ``stage`` to every sub-env of a ``UASSep-v0`` vector env (module docstring).

    Args:
        envs: The vector env (or a vector wrapper of it).
        stage: Any :class:`~uas_sep_env.stages.Stage` (a fresh copy is used).

    Attributes:
        plan: The simulator's plan the stage was handed to, or ``None`` (post hoc).
    """

    def __init__(self, envs: gym.vector.VectorEnv, stage: Stage) -> None:
        if not isinstance(envs, gym.vector.VectorEnv):
            raise TypeError(f"envs must be a Gymnasium VectorEnv, got {type(envs).__name__}; for a "
                            "single env use the wrappers of uas_sep_env.wrappers")
        if not isinstance(stage, Stage):
            raise TypeError(f"stage must be a uas_sep_env.stages.Stage, got {type(stage).__name__}")
        super().__init__(envs)
        layout, self._n = _vector_layout(envs)
        self.stage = stage.fresh()
        self.stage.layout = layout
        self._input_layout = layout
        self._airspace = find_airspace(envs.unwrapped)
        if self._airspace is None:
            raise TypeError("VectorStageWrapper needs the batched UASSep core (vector_entry_point mode)")
        if not isinstance(self.stage, ObservationStage | ActionStage):
            raise TypeError(f"{type(stage).__name__} is neither an ObservationStage nor an ActionStage")
        self.plan = hand_over(envs, self.stage, VectorStageWrapper)
        self.layout = layout
        if isinstance(self.stage, ObservationStage):
            self.layout = self.stage.output_layout(layout)
            self.single_observation_space = dict_space(envs.single_observation_space["active"],
                                                       self.layout, self._n)
            self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._last: StageContext | None = None  # post hoc: the context of the last observation
        self._last_rows: np.ndarray | None = None
        self._started = False
        self._counts = np.zeros((self.num_envs, 3), dtype=np.int64)

    def _context(self, observation: dict[str, Any], info: dict[str, Any]) -> StageContext:
        rows = torch.from_numpy(np.ascontiguousarray(observation["observation"]))
        check_finite_rows(self._input_layout, rows, f"observation reaching {type(self).__name__}")
        active = torch.from_numpy(np.asarray(observation["active"]).astype(bool))
        remote = to_tensor_dict(info.get("remote_id"), (self.num_envs, self._n), rows.device)
        return env_context(self._airspace, rows, active, self._input_layout, remote_id=remote,
                           from_simulator=False)

    def _observe(self, observation: dict[str, Any], info: dict[str, Any], restarted: np.ndarray,
                 only: np.ndarray | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
        """Apply the stage post hoc; with ``only`` (a partial reset), only those rows are new:
        the others keep what this wrapper returned last (their state does not advance)."""
        self._started = True
        if self.plan is not None:  # the simulator ran the stage: its output came up
            return observation, info
        ctx = self._context(observation, info)
        if only is not None:
            ctx.rows = torch.from_numpy(only)
        if isinstance(self.stage, ActionStage):
            self._last = ctx
            return observation, info
        stage = self.stage
        assert isinstance(stage, ObservationStage)
        if restarted.any():
            stage.reset(torch.from_numpy(restarted), ctx)
        rows = stage.transform(ctx).numpy().astype(np.float32, copy=False)
        if only is not None and self._last_rows is not None:
            rows = np.where(only[:, None, None], rows, self._last_rows)
        self._last_rows = rows
        out = dict(observation)
        out["observation"] = rows
        published = stage.broadcast(ctx)
        if published:
            info = dict(info)
            info["remote_id"] = {**info.get("remote_id", {}),
                                 **{k: v.cpu().numpy() for k, v in published.items()}}
        return out, info

    def reset(self, *, seed: int | list[int] | None = None,
              options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        mask = None if options is None else options.get("reset_mask")
        observation, info = self.env.reset(seed=seed, options=options)
        if mask is None:
            self._counts[:] = 0
            return self._observe(observation, info, np.ones(self.num_envs, dtype=bool))
        mask = np.asarray(mask, dtype=bool)
        self._counts[mask] = 0
        return self._observe(observation, info, mask, only=mask)

    def step(self, actions: Any) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        restarting = self._airspace_pending()
        if isinstance(self.stage, ActionStage):
            actions, report = self._filter(actions, restarting)
        observation, reward, terminated, truncated, info = self.env.step(actions)
        if isinstance(self.stage, ActionStage):
            info = dict(info)
            key = self.stage.report_key
            info[key] = report
            self._counts[restarting] = 0
            self._counts += np.stack([report["decisions"], report["overridden"].sum(-1),
                                      report["infeasible"].sum(-1)], -1)
            ended = np.asarray(terminated) | np.asarray(truncated)
            if ended.any():
                d, o, i = self._counts.T
                info[f"{key}_episode"] = {
                    "override_rate": np.array([rate(a, b) for a, b in zip(o, d, strict=True)]),
                    "infeasibility_rate": np.array([rate(a, b) for a, b in zip(i, d, strict=True)]),
                    "decisions": d.copy(), "overrides": o.copy(), "infeasible": i.copy()}
                info[f"_{key}_episode"] = ended.copy()
        observation, info = self._observe(observation, info, restarting)
        return observation, reward, terminated, truncated, info

    def _airspace_pending(self) -> np.ndarray:
        pending = getattr(self.env.unwrapped, "autoreset_pending", None)
        return np.zeros(self.num_envs, dtype=bool) if pending is None else np.asarray(pending, dtype=bool)

    def _decide(self, nominal: torch.Tensor, waiting: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """``(deciding, action, overridden, infeasible)`` ``(B, N)`` and the diagnostics of the
        stage's decision on ``nominal`` codes (``waiting``: ``(B, 1)`` sub-envs about to
        restart, whose action is no decision)."""
        stage = self.stage
        assert isinstance(stage, ActionStage)
        if self.plan is not None:  # the assessment the simulator's plan made
            active, _, assessment = self.plan.pending(stage)
            deciding = active & ~waiting
            if bool(waiting.any()):  # again, without them
                assessment = self.plan.reassessed(stage, deciding)
            return (deciding, *stage.choose(assessment, nominal, deciding), assessment.extras)
        ctx = self._last
        assert ctx is not None
        deciding = ctx.active & ~waiting
        decision = stage.decide(ctx.with_active(deciding), nominal)
        return deciding, decision.action, decision.overridden, decision.infeasible, decision.extras

    def _filter(self, actions: Any, restarting: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        if not self._started:
            raise gym.error.ResetNeeded("call reset() before step()")
        codes = np.asarray(check_action_codes(actions, (self.num_envs, self._n), name="actions"),
                           dtype=np.int64)
        # Sub-envs about to restart ignore their action: no decision there.
        deciding, action, overridden, infeasible, extras = self._decide(
            torch.from_numpy(codes), torch.from_numpy(restarting).unsqueeze(-1))
        filtered = action.numpy()
        report = {
            "nominal_action": codes, "filtered_action": filtered,
            "overridden": overridden.numpy(), "infeasible": infeasible.numpy(),
            **{k: v.cpu().numpy() for k, v in extras.items()},
            "decisions": deciding.sum(-1).numpy(),
        }
        return filtered, report
