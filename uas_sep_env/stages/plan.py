"""The one plan: a stage stack given to the simulator at construction.

``BatchedAirspace(..., stages=StagePlan([threat, *filters]))`` (and ``UASSep-v0``, the vector
env, taking ``stages=[...]``) runs the stack itself, innermost first, as a Gymnasium wrapper
stack ``filter_n(...filter_1(threat(env)))`` would, with the same results bit for bit:

* the plan is made once, at construction: its *prefix* is the first stage's sensing-threat
  form followed by the unbroken sensing-filter forms after it (:mod:`uas_sep_env.sensing_threat`,
  :mod:`uas_sep_env.sensing_filter`); that plan is set on the simulator for good, so every
  sensing pass (steps and resets, whole or partial) writes its rows under it;
* the stages after the prefix run in torch on the rows the pass wrote, after every step and
  reset; the simulator restarts their state for exactly the rows it restarts;
* each action filter keeps its assessment (the pass's, or its own on the rows it receives);
  :meth:`StagePlan.decide` applies their choices to the policy's codes outermost first and
  returns their reports (:attr:`uas_sep_env.core.StepResult.reports`), which the envs turn
  into ``info`` entries with :class:`ReportTally`.

Parameters are read before every pass (a ``(B,)`` tensor edited in place is noticed); a
parameter that starts to require a gradient, or moves off the CPU, after construction is
refused (build the env again).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from uas_sep_env.layout import ObservationLayout
from uas_sep_env.sensing_filter import SensingFilter, SensingPlan
from uas_sep_env.sensing_threat import SensingThreat

from . import _in_sensing as in_sensing
from ._env_context import env_context, to_tensor_dict
from .base import ActionStage, Assessment, ObservationStage, Stage, rate
from .context import StageContext

__all__ = ["StagePlan", "ReportTally", "as_plan"]


def as_plan(stages: StagePlan | Sequence[Stage] | None) -> StagePlan | None:
    """``stages`` as a :class:`StagePlan` (a sequence of stages is compiled; ``None`` stays)."""
    if stages is None or isinstance(stages, StagePlan):
        return stages
    return StagePlan(stages)


class StagePlan:
    """A stage stack, innermost first, compiled for one simulator (module docstring).

    Args:
        stages: Observation and action stages, innermost (nearest the simulator) first;
            each is used as its own fresh copy (:meth:`Stage.fresh`).

    Attributes:
        stages: The stages (fresh copies), in order.
        layouts: The layout each stage reads (the previous observation stage's output layout).
        layout: The layout of the stack's output (the observation bounds the envs declare).
        in_pass: How many leading stages the simulator's sensing pass applies.
    """

    def __init__(self, stages: Sequence[Stage]) -> None:
        if isinstance(stages, Stage) or not isinstance(stages, Sequence):
            raise TypeError(f"stages must be a sequence of uas_sep_env.stages.Stage, got {type(stages).__name__}")
        for k, stage in enumerate(stages):
            if not isinstance(stage, ObservationStage | ActionStage):
                raise TypeError(f"stages[{k}] must be an ObservationStage or an ActionStage, "
                                f"got {type(stage).__name__}")
        keys = [s.report_key for s in stages if isinstance(s, ActionStage)]
        if len(set(keys)) != len(keys):
            raise ValueError(f"two action filters report under the same key: {keys}")
        self.stages: tuple[Stage, ...] = tuple(s.fresh() for s in stages)
        self.layouts: tuple[ObservationLayout, ...] = ()
        self.layout: ObservationLayout | None = None
        self.in_pass = 0
        self._airspace: Any = None
        self._plan: SensingPlan | None = None
        self._last: list[torch.Tensor | None] = [None] * len(self.stages)  # observation stages' outputs
        # Per action stage: (active (B, N), its context (None: in the pass), its assessment).
        self._pending: dict[int, tuple[torch.Tensor, StageContext | None, Assessment]] = {}

    def __repr__(self) -> str:
        return f"StagePlan({list(self.stages)!r})"

    # ------------------------------------------------------------------ construction
    def attach(self, airspace: Any) -> None:
        """Compile the plan for ``airspace`` (once; a plan belongs to one simulator)."""
        if self._airspace is not None:
            raise ValueError("this StagePlan already belongs to a simulator; give each simulator its own")
        self._airspace = airspace
        layout, layouts = airspace.layout, []
        for stage in self.stages:
            stage.layout = layout
            layouts.append(layout)
            if isinstance(stage, ObservationStage):
                layout = stage.output_layout(layout)
        self.layouts, self.layout = tuple(layouts), layout
        threat, filters = self._forms()
        self.in_pass = (threat is not None) + len(filters)
        self._plan = None if self.in_pass == 0 else in_sensing.plan_of(None, threat, filters)

    def _forms(self, count: int | None = None) -> tuple[SensingThreat | None, list[SensingFilter]]:
        """The sensing forms of the leading stages (at most ``count`` of them: the plan's)."""
        airspace, limit = self._airspace, len(self.stages) if count is None else count
        threat = in_sensing.threat_of(self.stages[0], airspace, per_aircraft=True) if self.stages and limit else None
        filters: list[SensingFilter] = []
        for stage in self.stages[(threat is not None):limit]:
            form = in_sensing.filter_of(stage, airspace)
            if form is None:
                break
            filters.append(form)
        return threat, filters

    def sensing_plan(self) -> SensingPlan | None:
        """The plan the simulator's next pass writes under (``None``: the truth)."""
        if self._plan is None:
            return None
        threat, filters = self._forms(self.in_pass)
        if (threat is not None) + len(filters) != self.in_pass:
            raise ValueError("a parameter of a stage the simulator's pass applies now requires a gradient or "
                             "lives off the CPU; build the env again to run that stage in torch")
        self._plan = in_sensing.plan_of(self._plan, threat, filters)
        return self._plan

    # ------------------------------------------------------------------ after a pass
    def observed(self, result: Any, restarted: torch.Tensor | None, partial: bool) -> None:
        """Run the stages after the pass on ``result``'s rows and write the stack's output
        into ``result`` (``observation``, ``remote_id``). ``restarted``: ``(B,)`` bool rows
        whose episode starts now (their stage state restarts); ``partial``: a reset of those
        rows only (the other rows keep the outputs of the last call)."""
        airspace = self._airspace
        rows, active = result.observation, result.active
        remote: dict[str, torch.Tensor] = {}
        restarting = restarted is not None and bool(restarted.any())
        for k, stage in enumerate(self.stages):
            if k < self.in_pass:
                if isinstance(stage, ActionStage):
                    slack, least = airspace.assessment(self._plan, k - (self._plan.threat is not None))
                    self._pending[k] = (active, None, Assessment(slack, {"min_barrier": least}))
                elif isinstance(stage, ObservationStage) and stage.broadcast_fields:  # a per-aircraft model
                    remote.update(stage.broadcast(env_context(airspace, rows, active, self.layouts[k])))
                continue
            ctx = env_context(airspace, rows, active, self.layouts[k], remote_id=to_tensor_dict(
                remote, tuple(active.shape), rows.device))
            if partial:
                ctx.rows = restarted
            if isinstance(stage, ActionStage):
                self._pending[k] = (active, ctx, stage.assess(ctx))
                continue
            assert isinstance(stage, ObservationStage)
            if restarting:
                stage.reset(restarted, ctx)
            out = stage.transform(ctx)
            last = self._last[k]
            if partial and last is not None:
                out = torch.where(restarted.view(-1, 1, 1), out, last)
            self._last[k] = out
            remote.update(stage.broadcast(ctx))
            rows = out
        if self.in_pass < len(self.stages):
            result.observation = rows
        result.remote_id = remote

    def assessments(self) -> dict[str, Assessment]:
        """Each action filter's assessment of the current observation, by ``report_key``."""
        return {self.stages[k].report_key: pending[2] for k, pending in sorted(self._pending.items())}  # type: ignore[attr-defined]

    def decide(self, nominal: torch.Tensor, waiting: torch.Tensor | None
               ) -> tuple[torch.Tensor, dict[str, dict[str, torch.Tensor]]]:
        """The codes that fly and each action filter's report, outermost filter first (each
        filters what the filter outside it let through). ``waiting``: ``(B,)`` bool rows about
        to restart (their action is ignored: no decision there)."""
        codes = nominal if nominal.dtype == torch.long else nominal.long()
        reports: dict[str, dict[str, torch.Tensor]] = {}
        for k in sorted(self._pending, reverse=True):
            stage = self.stages[k]
            assert isinstance(stage, ActionStage)
            active, ctx, assessment = self._pending[k]
            deciding = active if waiting is None else active & ~waiting.view(-1, 1)
            if ctx is not None and waiting is not None:  # as a post-hoc filter: rows restarting are inactive
                assessment = stage.assess(ctx.with_active(deciding))
            action, overridden, infeasible = stage.choose(assessment, codes, deciding)
            extras = assessment.extras
            reports[stage.report_key] = {"nominal_action": codes, "filtered_action": action,
                                         "overridden": overridden, "infeasible": infeasible, **extras,
                                         "decisions": deciding.sum(-1)}
            codes = action
        return codes, reports


class ReportTally:
    """The envs' ``info`` entries of a :class:`StagePlan`'s reports, with each action filter's
    running episode counts (decisions, overrides, infeasible) per env row.

    Args:
        plan: The plan.
        num_envs: Rows ``B``.
    """

    def __init__(self, plan: StagePlan, num_envs: int) -> None:
        self.keys = [s.report_key for s in plan.stages if isinstance(s, ActionStage)]
        self.counts = {key: np.zeros((num_envs, 3), dtype=np.int64) for key in self.keys}

    def restart(self, rows: np.ndarray | None = None) -> None:
        """Zero the counts of ``rows`` (``(B,)`` bool; all if ``None``)."""
        for counts in self.counts.values():
            counts[slice(None) if rows is None else rows] = 0

    def info(self, result: Any, ended: np.ndarray, row: int | None = None,
             restarting: np.ndarray | None = None) -> dict[str, Any]:
        """The stack's ``info`` entries of ``result``: ``remote_id``, each filter's report
        and, for the rows of ``ended`` (``(B,)`` bool), its episode rates. ``row``: one
        env row (single env: ``(N,)`` arrays, ``decisions`` an int, rates as floats), else
        every row (vector env: batched, rates masked with ``"_" + key + "_episode"``);
        ``restarting``: rows whose counts restart before this step's count."""
        info: dict[str, Any] = {}
        if result.remote_id:
            info["remote_id"] = {k: _host(v, row) for k, v in result.remote_id.items()}
        for key, report in result.reports.items():
            entry = {k: _host(v, row) for k, v in report.items()}
            counts = self.counts[key]
            if restarting is not None:
                counts[restarting] = 0
            step = np.stack([report["decisions"].cpu().numpy(), report["overridden"].sum(-1).cpu().numpy(),
                             report["infeasible"].sum(-1).cpu().numpy()], -1)
            counts += step
            if row is not None:
                entry["decisions"] = int(entry["decisions"])
                info[key] = entry
                if ended[row]:
                    info[f"{key}_episode"] = _episode_rates(counts[row])
                continue
            info[key] = entry
            if ended.any():
                d, o, i = counts.T
                info[f"{key}_episode"] = {
                    "override_rate": np.array([rate(a, b) for a, b in zip(o, d, strict=True)]),
                    "infeasibility_rate": np.array([rate(a, b) for a, b in zip(i, d, strict=True)]),
                    "decisions": d.copy(), "overrides": o.copy(), "infeasible": i.copy()}
                info[f"_{key}_episode"] = ended.copy()
        return info


def _host(value: torch.Tensor, row: int | None) -> np.ndarray:
    array = value.cpu().numpy()
    return array if row is None else array[row]


def _episode_rates(counts: np.ndarray) -> dict[str, Any]:
    decisions, overrides, infeasible = (int(c) for c in counts)
    return {"override_rate": rate(overrides, decisions), "infeasibility_rate": rate(infeasible, decisions),
            "decisions": decisions, "overrides": overrides, "infeasible": infeasible}
