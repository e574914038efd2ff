"""The one plan: a stage stack given to the simulator at construction.

``BatchedAirspace(..., stages=StagePlan([threat, *filters]))`` (and ``UASSep-v0``, the vector
env, taking ``stages=[...]``) runs the stack itself, innermost first, as a Gymnasium wrapper
stack ``filter_n(...filter_1(threat(env)))`` would, with the same results bit for bit:

* the plan is made once, at construction: its *prefix* is the first stage's sensing-threat
  form followed by the unbroken sensing-filter forms after it (:mod:`uas_sep_env.simulator.sensing_threat`,
  :mod:`uas_sep_env.simulator.sensing_filter`); that plan is set on the simulator for good, so every
  sensing pass (steps and resets, whole or partial) writes its rows under it;
* the stages after the prefix run in torch on the rows the pass wrote, after every step and
  reset; the simulator restarts their state for exactly the rows it restarts;
* each action filter keeps its assessment (the pass's, or its own on the rows it receives);
  :meth:`StagePlan.decide` applies their choices to the policy's codes outermost first and
  returns their reports (:attr:`uas_sep_env.simulator.core.StepResult.reports`), which the envs turn
  into ``info`` entries (:class:`uas_sep_env.adapters.envs._reports.ReportTally`).

Parameters are read before every pass (a ``(B,)`` tensor edited in place is noticed); a
parameter that starts to require a gradient, or moves off the CPU, after construction is
refused (build the env again).

The user-facing wrappers and transforms (:class:`~uas_sep_env.stages.StageWrapper`,
:class:`~uas_sep_env.stages.vector.VectorStageWrapper`, :class:`~uas_sep_env.stages.StageTransform`
and the named ones) put their stage into the same plan when they sit directly on a simulator
adapter: :meth:`StagePlan.hand` appends them, when the stack is built (a wrapper's
construction, a transform chain's first reset), never per step. Those *handed* stages run as the
given ones do, but their adapters keep deciding and reporting: the plan leaves their action
choice to the adapter (:meth:`StagePlan.pending`) and reports only the stages it was given.
"""

from __future__ import annotations

import weakref
from collections.abc import Sequence
from typing import Any

import torch

from uas_sep_env.layout import ObservationLayout
from uas_sep_env.simulator.sensing_filter import SensingFilter, SensingPlan
from uas_sep_env.simulator.sensing_threat import SensingThreat

from ._env_context import env_context, to_tensor_dict
from ._forms import filter_of, plan_of, threat_of
from .base import ActionStage, Assessment, ObservationStage, Stage
from .context import StageContext

__all__ = ["StagePlan", "as_plan", "hand_to"]


def as_plan(stages: StagePlan | Sequence[Stage] | None) -> StagePlan | None:
    """``stages`` as a :class:`StagePlan` (a sequence of stages is compiled; ``None`` stays)."""
    if stages is None or isinstance(stages, StagePlan):
        return stages
    return StagePlan(stages)


def hand_to(airspace: Any, stages: Sequence[Stage], owner: object | None = None,
            decides: bool = False) -> tuple[StagePlan, bool]:
    """Hand ``stages`` to ``airspace``'s plan (:meth:`~uas_sep_env.simulator.core.BatchedAirspace.hand_stages`),
    starting an empty plan where it was built without one; ``(the plan, whether it changed)``.
    ``decides``: the plan also decides the handed action stages and reports their decisions
    (as for given ones), instead of the adapter that handed them."""
    changed = airspace.hand_stages(stages, owner, None if airspace.stages is not None else StagePlan([]))
    airspace.stages.decides_handed = decides
    return airspace.stages, changed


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
        _check_stages(stages)
        self.stages: tuple[Stage, ...] = tuple(s.fresh() for s in stages)
        self.given = len(self.stages)  # the stages the simulator decides and reports itself
        self.layouts: tuple[ObservationLayout, ...] = ()
        self.layout: ObservationLayout | None = None
        self.in_pass = 0
        self._airspace: Any = None
        self._owner: weakref.ref[Any] | None = None  # whose handed stages these are
        self._plan: SensingPlan | None = None
        self._last: list[torch.Tensor | None] = [None] * len(self.stages)  # observation stages' outputs
        # Per action stage: (active (B, N), its context (None: in the pass), its assessment).
        self._pending: dict[int, tuple[torch.Tensor, StageContext | None, Assessment]] = {}
        # Per action stage the pass assessed: what the pass left, (slack, least barrier).
        self._passed: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}
        self.decides_handed = False  # whether decide() takes the handed action stages too (hand_to)

    def __repr__(self) -> str:
        return f"StagePlan({list(self.stages)!r})"

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_owner"] = None  # a weak reference does not pickle; a copy belongs to no owner yet
        return state

    # ------------------------------------------------------------------ construction
    def attach(self, airspace: Any) -> None:
        """Compile the plan for ``airspace`` (once; a plan belongs to one simulator)."""
        if self._airspace is not None:
            raise ValueError("this StagePlan already belongs to a simulator; give each simulator its own")
        self._airspace = airspace
        self._compile()

    @property
    def keeps_output(self) -> bool:
        """Whether an observation stage after the pass keeps the tensor the stack hands out
        (its output, for a partial reset), so an adapter that lets users write into the
        observation must hand out a copy. Action stages keep only their assessment."""
        return any(isinstance(stage, ObservationStage) for stage in self.stages[self.in_pass:])

    @property
    def handed(self) -> tuple[Stage, ...]:
        """The stages adapters handed over (:meth:`hand`), innermost first."""
        return self.stages[self.given:]

    def hand(self, stages: Sequence[Stage], owner: object | None = None) -> bool:
        """Make ``stages`` (the adapters' own stage objects, innermost first) the stages run
        after the given ones, replacing those handed before; whether that changed the plan
        (then the simulator must be reset before its next step). ``owner``: the object whose
        stages these are; while another owner's handed stages stand and it lives, they are
        not replaced.

        Raises:
            ValueError: another owner's stages stand.
        """
        handed = tuple(stages)
        if len(handed) == len(self.handed) and all(a is b for a, b in zip(handed, self.handed, strict=True)):
            return False
        previous = self._owner() if self._owner is not None else None
        if self.handed and previous is not None and previous is not owner:
            raise ValueError("this simulator already runs the stages another env's transforms handed it; "
                             "build each transformed env on a base env of its own")
        self._owner = None if owner is None else weakref.ref(owner)
        _check_stages(self.stages[:self.given] + handed)
        self.stages = self.stages[:self.given] + handed
        self._last = [None] * len(self.stages)
        self._pending, self._passed = {}, {}
        self._compile()
        return True

    def _compile(self) -> None:
        layout, layouts = self._airspace.layout, []
        for stage in self.stages:
            stage.layout = layout
            layouts.append(layout)
            if isinstance(stage, ObservationStage):
                layout = stage.output_layout(layout)
        self.layouts, self.layout = tuple(layouts), layout
        threat, filters = self._forms()
        self.in_pass = (threat is not None) + len(filters)
        self._plan = None if self.in_pass == 0 else plan_of(None, threat, filters)

    def _forms(self, count: int | None = None) -> tuple[SensingThreat | None, list[SensingFilter]]:
        """The sensing forms of the leading stages (at most ``count`` of them: the plan's)."""
        airspace, limit = self._airspace, len(self.stages) if count is None else count
        threat = threat_of(self.stages[0], airspace) if self.stages and limit else None
        filters: list[SensingFilter] = []
        for stage in self.stages[(threat is not None):limit]:
            form = filter_of(stage, airspace)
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
        self._plan = plan_of(self._plan, threat, filters)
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
                    self._pending[k] = (active, None, stage.pass_assessment(slack, least, active))
                    self._passed[k] = (slack, least)
                elif isinstance(stage, ObservationStage) and stage.broadcast_fields:  # a per-aircraft model
                    remote.update(stage.broadcast(env_context(airspace, rows, active, self.layouts[k])))
                continue
            ctx = env_context(airspace, rows, active, self.layouts[k], remote_id=to_tensor_dict(
                remote, tuple(active.shape), rows.device))
            if partial:
                ctx.rows = restarted
            if isinstance(stage, ActionStage):
                assessment = stage.assess(ctx)
                if partial and k in self._pending:
                    assessment = _kept_for_other_rows(assessment, self._pending[k][2], restarted)
                self._pending[k] = (active, ctx, assessment)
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

    @property
    def deciding(self) -> int:
        """How many leading stages' action stages :meth:`decide` decides: the given ones, and
        the handed ones where their adapter let the plan decide (:func:`hand_to`)."""
        return len(self.stages) if self.decides_handed else self.given

    def assessments(self) -> dict[str, Assessment]:
        """Each action filter's assessment of the current observation that :meth:`decide`
        decides on (the given ones, and the handed ones with :attr:`decides_handed`), by
        ``report_key``."""
        return {self.stages[k].report_key: pending[2]  # type: ignore[attr-defined]
                for k, pending in sorted(self._pending.items()) if k < self.deciding}

    def pending(self, stage: Stage) -> tuple[torch.Tensor, StageContext | None, Assessment]:
        """For the adapter that handed the action stage ``stage``: ``(active (B, N), context,
        assessment)`` of the current observation (``context`` ``None`` where the pass assessed;
        else the one the stage assessed, for a decision over fewer aircraft)."""
        k = next(k for k, s in enumerate(self.stages) if s is stage)
        return self._pending[k]

    def reassessed(self, stage: Stage, deciding: torch.Tensor) -> Assessment:
        """The action stage ``stage``'s assessment of the current observation over the
        ``deciding`` ``(B, N)`` aircraft only (fewer than it assessed: rows about to restart
        decide nothing), as a post-hoc stage gives it: assessed again in torch, or from what
        the pass left."""
        return self._reassessed(next(k for k, s in enumerate(self.stages) if s is stage), deciding)

    def _reassessed(self, k: int, deciding: torch.Tensor) -> Assessment:
        stage = self.stages[k]
        assert isinstance(stage, ActionStage)
        _, ctx, _ = self._pending[k]
        if ctx is not None:
            return stage.assess(ctx.with_active(deciding))
        return stage.pass_assessment(*self._passed[k], deciding)

    def decide(self, nominal: torch.Tensor, waiting: torch.Tensor | None
               ) -> tuple[torch.Tensor, dict[str, dict[str, torch.Tensor]]]:
        """The codes that fly and each action filter's report, outermost filter first (each
        filters what the filter outside it let through). ``waiting``: ``(B,)`` bool rows about
        to restart (their action is ignored: no decision there)."""
        codes = nominal if nominal.dtype == torch.long else nominal.long()
        reports: dict[str, dict[str, torch.Tensor]] = {}
        for k in sorted((k for k in self._pending if k < self.deciding), reverse=True):
            stage = self.stages[k]
            assert isinstance(stage, ActionStage)
            active, ctx, assessment = self._pending[k]
            deciding = active if waiting is None else active & ~waiting.view(-1, 1)
            if waiting is not None and (ctx is not None or bool(waiting.any())):  # rows restarting decide nothing
                assessment = self._reassessed(k, deciding)
            action, overridden, infeasible = stage.choose(assessment, codes, deciding)
            extras = assessment.extras
            reports[stage.report_key] = {"nominal_action": codes, "filtered_action": action,
                                         "overridden": overridden, "infeasible": infeasible, **extras,
                                         "decisions": deciding.sum(-1)}
            codes = action
        return codes, reports


def _kept_for_other_rows(new: Assessment, old: Assessment, restarted: torch.Tensor) -> Assessment:
    """``new`` on the ``restarted`` ``(B,)`` rows, ``old`` (the last step's) on the others: a
    partial reset leaves the other rows as they were, and their assessment with them (the
    rows the simulator kept for them may since have been written into by a user's
    transform, as the TorchRL env hands its observation out uncopied)."""
    if old.slack.shape != new.slack.shape or set(old.extras) != set(new.extras):
        return new

    def merged(fresh: torch.Tensor, kept: torch.Tensor) -> torch.Tensor:
        rows = restarted.to(fresh.device).view(-1, *([1] * (fresh.ndim - 1)))
        return torch.where(rows, fresh, kept)

    return Assessment(merged(new.slack, old.slack),
                      {key: merged(value, old.extras[key]) for key, value in new.extras.items()})


def _check_stages(stages: Sequence[Stage]) -> None:
    for k, stage in enumerate(stages):
        if not isinstance(stage, ObservationStage | ActionStage):
            raise TypeError(f"stages[{k}] must be an ObservationStage or an ActionStage, "
                            f"got {type(stage).__name__}")
    keys = [s.report_key for s in stages if isinstance(s, ActionStage)]
    if len(set(keys)) != len(keys):
        raise ValueError(f"two action filters report under the same key: {keys}")
