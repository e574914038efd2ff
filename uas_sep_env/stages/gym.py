"""Any stage as a Gymnasium wrapper of ``UASSep-v0`` (single env).

``StageWrapper(env, stage)`` applies an :class:`~uas_sep_env.stages.ObservationStage` to every
observation (and widens the observation space truthfully), or runs an
:class:`~uas_sep_env.stages.ActionStage` on every action against the observation this
wrapper last returned (what the policy saw). Directly on ``UASSep-v0`` (through Gymnasium's
pass-through wrappers and other stage wrappers only) the wrapper hands its stage to the
simulator when it is built (:mod:`uas_sep_env.stages._handover`): the simulator's plan runs it,
inside its compiled sensing pass where the stage has a form for it, and the wrapper only
decides and reports; behind anything else it runs the stage after the step, in torch, on the
rows it receives (which then decide what an intruder is). The named wrappers of
:mod:`uas_sep_env.wrappers` (``GNSSDegradation``, ``ObservationFilter``, ``CBFActionFilter``,
...) are this class with the stage built from keyword arguments.

Info: an observation stage that publishes Remote ID quantities adds them to
``info["remote_id"]`` (``(N,)`` arrays by name); an action stage adds
``info[report_key]`` each step (``nominal_action``, ``filtered_action``, ``overridden``,
``infeasible``, its diagnostics, ``decisions``) and, at the episode's end,
``info[report_key + "_episode"]`` with the override and infeasibility rates over the
episode's active-aircraft decisions.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from uas_sep_env.filters.pairs import check_finite_rows
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.validation import check_action_codes

from ._env_context import env_context, find_airspace, to_tensor_dict
from ._handover import hand_over
from ._spec import stage_from_spec, stage_spec
from ._units import check_physical_bounds
from .base import ActionStage, ObservationStage, Stage, rate
from .context import StageContext

__all__ = ["StageWrapper", "inner_layout", "dict_space", "episode_rates"]


def inner_layout(env: gym.Env) -> tuple[ObservationLayout, int]:
    """The layout of the observations ``env`` returns and its number of flight slots ``N``.

    Reads the nearest ``layout`` attribute down the wrapper stack (a stage wrapper's widened
    layout, else the base env's) and checks that the observation space is the ``UASSep-v0``
    Dict space ``observation (N, F)`` Box + ``active`` MultiBinary.

    Raises:
        TypeError: the stack does not produce ``UASSep-v0`` observations, or is a vector env
            (use :class:`uas_sep_env.stages.vector.VectorStageWrapper`).
    """
    if isinstance(env, gym.vector.VectorEnv):
        raise TypeError("this is a Gymnasium vector env; wrap it with the wrappers of "
                        "uas_sep_env.wrappers.vector instead")
    try:
        layout = env.get_wrapper_attr("layout")
    except AttributeError as error:
        raise TypeError("the wrapped env must be UASSep-v0 (or a wrapper of it) exposing an "
                        "ObservationLayout as `layout`") from error
    if not isinstance(layout, ObservationLayout):
        raise TypeError(f"env.layout must be an ObservationLayout, got {type(layout).__name__}")
    space = env.observation_space
    if not (isinstance(space, spaces.Dict) and isinstance(space.get("observation"), spaces.Box)
            and "active" in space.spaces):
        raise TypeError("the wrapped env must return UASSep-v0 Dict observations "
                        f"{{'observation': Box(N, F), 'active': MultiBinary(N)}}, got {space}")
    box = space["observation"]
    if len(box.shape) != 2 or box.shape[1] != layout.size:
        raise TypeError(f"observation Box must have shape (N, {layout.size}), got {box.shape}")
    check_physical_bounds(box.low, box.high, layout, "a stage wrapper")
    return layout, int(box.shape[0])


def dict_space(active_space: spaces.Space, layout: ObservationLayout, n: int) -> spaces.Dict:
    """The ``UASSep-v0`` Dict space with the ``observation`` Box bounds taken from ``layout``."""
    low, high = layout.bounds()
    return spaces.Dict({
        "observation": spaces.Box(np.tile(low, (n, 1)), np.tile(high, (n, 1)), dtype=np.float32),
        "active": active_space,
    })


def episode_rates(counts: np.ndarray) -> dict[str, Any]:
    """``info[report_key + "_episode"]`` from ``(decisions, overrides, infeasible)`` counts."""
    decisions, overrides, infeasible = (int(c) for c in counts)
    return {"override_rate": rate(overrides, decisions), "infeasibility_rate": rate(infeasible, decisions),
            "decisions": decisions, "overrides": overrides, "infeasible": infeasible}


class StageWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Apply ``stage`` to a ``UASSep-v0`` stack (module docstring).

    Args:
        env: ``UASSep-v0`` or a wrapper of it.
        stage: Any :class:`~uas_sep_env.stages.Stage`; the wrapper works on its own fresh
            copy (:meth:`Stage.fresh`), so one stage object can configure many envs. Or a
            registry name (``"module:Class"`` for an unregistered stage) with ``arguments``:
            what ``env.spec`` records, as plain data, so ``env.spec.to_json()`` and
            ``gym.make(env.spec)`` work (:mod:`uas_sep_env.stages._spec`).
        arguments: The stage's keyword arguments when ``stage`` is a name.

    Attributes:
        plan: The simulator's :class:`~uas_sep_env.stages.plan.StagePlan` the stage was
            handed to, or ``None`` (the stage runs post hoc).

    Raises:
        ValueError: the env below already runs the stages of another wrapper stack.
    """

    def __init__(self, env: gym.Env, stage: Stage | str, arguments: dict[str, Any] | None = None) -> None:
        stage = stage_from_spec(stage, arguments)
        if not getattr(self, "_args_recorded", False):
            gym.utils.RecordConstructorArgs.__init__(self, **stage_spec(stage))
        gym.Wrapper.__init__(self, env)
        layout, self._n = inner_layout(env)
        self.stage = stage.fresh()
        self.stage.layout = layout
        self._input_layout = layout
        self._airspace = find_airspace(env)
        if not isinstance(self.stage, ObservationStage | ActionStage):
            raise TypeError(f"{type(stage).__name__} is neither an ObservationStage nor an ActionStage")
        self.plan = hand_over(env, self.stage, StageWrapper)
        if isinstance(self.stage, ObservationStage):
            self.layout = self.stage.output_layout(layout)
            self.observation_space = dict_space(env.observation_space["active"], self.layout, self._n)
        self._last: StageContext | None = None  # post hoc: the context of the last observation
        self._started = False
        self._counts = np.zeros(3, dtype=np.int64)  # decisions, overrides, infeasible

    # ------------------------------------------------------------------ post hoc
    def _context(self, observation: dict[str, Any], info: dict[str, Any]) -> StageContext:
        rows = torch.from_numpy(np.ascontiguousarray(observation["observation"])).unsqueeze(0)
        check_finite_rows(self._input_layout, rows, f"observation reaching {type(self).__name__}")
        active = torch.from_numpy(np.asarray(observation["active"]).astype(bool)).unsqueeze(0)
        ids = info.get("intruder_ids")
        ids_t = None if ids is None else torch.as_tensor(np.asarray(ids), dtype=torch.long).unsqueeze(0)
        remote = to_tensor_dict(info.get("remote_id"), (1, self._n), rows.device)
        return env_context(self._airspace, rows, active, self._input_layout, intruder_ids=ids_t,
                           remote_id=remote, from_simulator=False)  # rows: never written

    def _observe(self, observation: dict[str, Any], info: dict[str, Any],
                 reset: bool) -> tuple[dict[str, Any], dict[str, Any]]:
        self._started = True
        if self.plan is not None:  # the simulator ran the stage: its output came up
            return observation, info
        ctx = self._context(observation, info)
        if isinstance(self.stage, ActionStage):
            self._last = ctx
            return observation, info
        stage = self.stage
        assert isinstance(stage, ObservationStage)
        if reset:
            stage.reset(torch.ones(1, dtype=torch.bool), ctx)
        rows = stage.transform(ctx)
        out = dict(observation)
        out["observation"] = rows[0].numpy().astype(np.float32, copy=False)
        published = stage.broadcast(ctx)
        if published:
            info = dict(info)
            info["remote_id"] = {**info.get("remote_id", {}),
                                 **{k: v[0].cpu().numpy() for k, v in published.items()}}
        return out, info

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        observation, info = self.env.reset(seed=seed, options=options)
        self._counts[:] = 0
        return self._observe(observation, info, reset=True)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if isinstance(self.stage, ActionStage):
            return self._filtered_step(action)
        observation, reward, terminated, truncated, info = self.env.step(action)
        observation, info = self._observe(observation, info, reset=False)
        return observation, reward, terminated, truncated, info

    def _decide(self, nominal: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """``(active, action, overridden, infeasible)`` ``(1, N)`` and the diagnostics of the
        stage's decision on ``nominal`` codes against the last observation."""
        stage = self.stage
        assert isinstance(stage, ActionStage)
        if self.plan is not None:  # the assessment the simulator's plan made
            active, _, assessment = self.plan.pending(stage)
            return (active, *stage.choose(assessment, nominal, active), assessment.extras)
        assert self._last is not None
        decision = stage.decide(self._last, nominal)
        return decision.active, decision.action, decision.overridden, decision.infeasible, decision.extras

    def _filtered_step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if not self._started:
            raise gym.error.ResetNeeded("call reset() before step()")
        stage = self.stage
        assert isinstance(stage, ActionStage)
        codes = np.asarray(check_action_codes(action, (self._n,)), dtype=np.int64)
        active, chosen, overridden, infeasible, extras = self._decide(torch.from_numpy(codes).unsqueeze(0))
        filtered = chosen[0].numpy()
        observation, reward, terminated, truncated, info = self.env.step(filtered)
        report: dict[str, Any] = {
            "nominal_action": codes,
            "filtered_action": filtered,
            "overridden": overridden[0].numpy(),
            "infeasible": infeasible[0].numpy(),
            **{k: v[0].cpu().numpy() for k, v in extras.items()},
            "decisions": int(active[0].sum()),
        }
        self._counts += (report["decisions"], int(report["overridden"].sum()),
                         int(report["infeasible"].sum()))
        info = dict(info)
        info[stage.report_key] = report
        if terminated or truncated:
            info[f"{stage.report_key}_episode"] = episode_rates(self._counts)
        observation, info = self._observe(observation, info, reset=False)
        return observation, reward, terminated, truncated, info

    # ------------------------------------------------------------------ running rates
    @property
    def override_rate(self) -> float:
        """Overridden fraction of this episode's active-aircraft decisions so far."""
        return rate(float(self._counts[1]), float(self._counts[0]))

    @property
    def infeasibility_rate(self) -> float:
        """Infeasible fraction of this episode's active-aircraft decisions so far."""
        return rate(float(self._counts[2]), float(self._counts[0]))
