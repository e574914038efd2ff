"""Stages run inside the simulator's sensing pass (:mod:`uas_sep_env.sensing_threat`,
:mod:`uas_sep_env.sensing_filter`).

An adapter whose observation stage sits directly on the simulator (nothing in between that
could change the rows) asks for the stage's sensing form with :func:`threat_of`, sets it on
the simulator around the calls that sense (:meth:`~uas_sep_env.core.BatchedAirspace.sense_under`),
and then takes the stage's output from :func:`stage_rows`: the rows as they came where the
sensing pass already wrote them degraded, the post-hoc stage elsewhere. Safety filters that
follow it unbroken (or sit first themselves) join the same pass with their
:func:`filter_of` form, in order: each adapter of the chain is :class:`Armed` with its place,
and takes its output from the pass (the rows as they are, :func:`planned_assessment`) when
every row carries the plan; otherwise the chain's first adapter hands the truth's rows back
(:func:`truth_back`) and every stage runs post hoc. The result is the post-hoc stages' bit for
bit (``tests/stages/test_in_sensing.py``, ``tests/stages/test_in_sensing_filters.py``); only
the cost moves.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
import torch

from uas_sep_env.filters.fused import offer_sensed_pairs
from uas_sep_env.sensing_filter import SensingFilter, SensingPlan
from uas_sep_env.sensing_threat import AircraftThreat, SensingThreat

from . import _chain as chain
from ._env_context import PASS_THROUGH
from .base import ActionStage, Assessment, ObservationStage, Stage
from .context import StageContext

__all__ = ["threat_of", "filter_of", "stage_rows", "on_simulator", "pass_on",
           "Armed", "plan_of", "arm_chain", "arm", "carried", "truth_back", "after_pass", "planned_assessment"]



def on_simulator(env: Any) -> bool:
    """Whether a Gymnasium env (or vector env) hands on the simulator's rows untouched: it is
    the ``UASSep-v0`` env itself, or only wrappers of :data:`PASS_THROUGH` lie between."""
    for _ in range(16):
        inner = getattr(env, "env", None)
        if inner is None or env is getattr(env, "unwrapped", None):
            return getattr(env, "airspace", None) is not None
        if type(env).__module__.split(".")[0] != "gymnasium" or type(env).__name__ not in PASS_THROUGH:
            return False
        env = inner
    return False


def checks_pending(env: Any) -> bool:
    """Whether a Gymnasium ``PassiveEnvChecker`` between ``env`` and the simulator still has its
    one check of ``reset`` or ``step`` to run. That call is then not planned into the sensing
    pass (the stages run post hoc, with equal results): the checker sees the simulator's own
    observations, which the space it checks against describes, instead of the stages' output
    (no false "obs is not within the observation space" warning)."""
    for _ in range(16):
        if type(env).__name__ == "PassiveEnvChecker" and not (env.checked_reset and env.checked_step):
            return True
        inner = getattr(env, "env", None)
        if inner is None or env is getattr(env, "unwrapped", None):
            return False
        env = inner
    return False


def _vouches(stage: Stage, form: str) -> bool:
    """The class that defines the stage's ``transform`` (``assess``) also defines its sensing
    ``form`` (a subclass that changes the transform does not inherit the sensing form)."""
    method = "assess" if isinstance(stage, ActionStage) else "transform"
    for cls in type(stage).__mro__:
        if method in cls.__dict__:
            return form in cls.__dict__
    return False


def threat_of(stage: Stage, airspace: Any | None, per_aircraft: bool = False) -> SensingThreat | AircraftThreat | None:
    """``stage``'s sensing form for ``airspace`` (its rows, its dtype), or ``None`` where it
    has none or the simulator cannot apply one (not the fused CPU kernel). ``per_aircraft``:
    a per-aircraft model's form (:class:`~uas_sep_env.sensing_threat.AircraftThreat`, which
    may publish Remote ID quantities) is accepted too (the simulator's own plan)."""
    if (airspace is None or getattr(airspace, "kernel", None) != "fused" or not isinstance(stage, ObservationStage)
            or not _vouches(stage, "sensing_threat")):
        return None
    form = stage.sensing_threat(airspace.num_envs, airspace.dtype)
    if isinstance(form, AircraftThreat):
        return form if per_aircraft else None
    return None if stage.broadcast_fields else form


def filter_of(stage: Stage, airspace: Any | None) -> SensingFilter | None:
    """``stage``'s sensing-filter form for ``airspace``, or ``None`` where it has none or the
    simulator cannot apply one."""
    if (airspace is None or getattr(airspace, "kernel", None) != "fused"
            or getattr(stage, "broadcast_fields", ()) or not _vouches(stage, "sensing_filter")):
        return None
    return stage.sensing_filter(airspace.num_envs, airspace.dtype)


class Armed(NamedTuple):
    """An adapter's place in the sensing plan armed for the env's next call.

    Attributes:
        plan: The plan the simulator was set to sense under.
        position: The adapter's place in ``plan.filters`` (``None``: it holds ``plan.threat``).
        last: It is the plan's last stage (it passes the recorded pairs on).
        members: For the chain's first adapter, every adapter armed (itself first), else ``()``.
    """

    plan: SensingPlan
    position: int | None
    last: bool
    members: tuple[Any, ...] = ()


def plan_of(previous: SensingPlan | None, threat: SensingThreat | None,
            filters: list[SensingFilter]) -> SensingPlan:
    """The plan of ``threat`` then ``filters``: ``previous`` itself while its parts are the
    same objects (the stages' cached forms; then matching it is an identity check)."""
    if (previous is not None and previous.threat is threat and len(previous.filters) == len(filters)
            and all(a is b for a, b in zip(previous.filters, filters, strict=True))):
        return previous
    return SensingPlan(threat, tuple(filters))


def arm_chain(first: Any, airspace: Any, outer: Callable[[Any], Any | None],
              previous: SensingPlan | None) -> SensingPlan | None:
    """Before the simulator senses (a step or a reset), for the adapter ``first`` on it: set
    the plan of its stage's threat (if it has one) and of every adapter that follows unbroken
    with a sensing-filter form, in order (``outer(adapter)``: the adapter just outside, or
    ``None``), and give each its :class:`Armed` place. The pass also records its pairs when an
    adapter follows the chain (it runs post hoc). ``previous``: the plan armed last (reused
    while its parts are the same). Returns the plan armed, ``None`` where none applies (the
    chain is empty, or the simulator cannot sense under it)."""
    first._keep(_armed=None)
    threat = threat_of(first.stage, airspace)
    members: list[Any] = [first] if threat is not None else []
    filters: list[SensingFilter] = []
    candidate = first if threat is None else outer(first)
    while candidate is not None:
        form = filter_of(candidate.stage, airspace)
        if form is None:
            break
        members.append(candidate)
        filters.append(form)
        candidate = outer(candidate)
    if not members:
        return None
    plan = plan_of(previous, threat, filters)
    if not airspace.sense_under(plan, record=candidate is not None):
        return None
    arm(members, plan)
    return plan


def arm(members: list[Any], plan: SensingPlan) -> None:
    """Give each adapter of a chain (the first first) its :class:`Armed` place in ``plan``."""
    offset = 0 if plan.threat is None else -1
    for k, member in enumerate(members):
        position = None if k == 0 and plan.threat is not None else k + offset
        member._keep(_armed=Armed(plan, position, k == len(members) - 1, tuple(members) if k == 0 else ()))


def carried(armed: Armed | None, airspace: Any | None) -> bool:
    """Whether every row of the simulator's current observation was written under the plan
    ``armed`` holds (then each stage's output is what the pass left)."""
    return armed is not None and airspace is not None and bool(airspace.rows_sensed_under(armed.plan).all())


def truth_back(armed: Armed, airspace: Any) -> torch.Tensor | None:
    """For the chain's first adapter when not every row carries a plan with filters (a reset
    outside the adapters sensed some rows without it): the rows to run the chain on post hoc
    instead, the truth's (``None``: the current rows are the truth already); every member
    is disarmed. A plan of a threat alone leaves its rows to :func:`stage_rows`."""
    for member in armed.members:
        member._keep(_armed=None)
    if airspace.rows_sensed_under(None).all():
        return None
    return airspace.true_observation()


def after_pass(armed: Armed | None, airspace: Any) -> tuple[Armed | None, torch.Tensor | None, SensingThreat | None]:
    """For an adapter after the call that sensed (``armed``: its place, ``None`` if it was not
    armed): ``(armed, truth, threat)``, at most one set. ``armed``: every row carries the plan
    (the adapter's output is the rows as they came; an action stage's is
    :func:`planned_assessment`); ``truth``: the ``(B, N, F)`` rows to run the stage on post
    hoc instead (:func:`truth_back`, the chain's first where rows were sensed without a plan
    with filters); ``threat``: a threat alone whose rows stay where they carry it
    (:func:`stage_rows`); all ``None``: post hoc on the rows as they came."""
    if armed is None:
        return None, None, None
    if carried(armed, airspace):
        return armed, None, None
    if armed.members and armed.plan.filters:
        return None, truth_back(armed, airspace), None
    return None, None, armed.plan.threat if armed.position is None else None


def planned_assessment(armed: Armed, airspace: Any) -> Assessment:
    """The assessment the pass made for the action stage ``armed`` for (every row carries it)."""
    slack, least = airspace.assessment(armed.plan, armed.position)
    return Assessment(slack, {"min_barrier": least})


def pass_on(stage: ObservationStage, airspace: Any, rows: torch.Tensor | None, adjacent: bool) -> None:
    """The stage call of an adapter whose stage the sensing pass already applied to every
    row: nothing to compute, but, as the post-hoc kernel would have, leave the pairs the pass
    recorded to the next stage when ``rows`` (the adapter's output) are the simulator's rows
    or an unchanged copy of them (``None``: they are not, nothing passes on). ``adjacent`` as
    for :class:`uas_sep_env.stages._chain.link`."""
    with chain.link(stage, adjacent):
        recorded = airspace.recorded_pairs() if rows is not None else None
        if recorded is not None:
            kept, columns, directions = recorded
            offer_sensed_pairs(airspace.layout, rows, airspace.slot_index(), kept, (columns, directions))


def stage_rows(stage: ObservationStage, ctx: StageContext, threat: SensingThreat | None,
               airspace: Any | None) -> torch.Tensor:
    """``stage``'s output for ``ctx`` (whose rows are the simulator's current ones), given that
    the rows the simulator wrote under ``threat`` already carry it."""
    done = None if threat is None or airspace is None else airspace.rows_sensed_under(threat)
    if done is None or not done.any():
        return stage.transform(ctx)
    if done.all():
        return ctx.observation
    # Some rows were sensed without it (e.g. reset outside the adapter): the stage on a copy,
    # kept where the rows are still the truth.
    degraded = stage.transform(ctx._replaced(owned=False))
    keep = torch.from_numpy(np.ascontiguousarray(done)).to(ctx.device).view(-1, 1, 1)
    return torch.where(keep, ctx.observation, degraded)
