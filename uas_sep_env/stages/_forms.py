"""A stage's form for the simulator's compiled sensing pass (:mod:`uas_sep_env.simulator.sensing_threat`,
:mod:`uas_sep_env.simulator.sensing_filter`), asked for by :class:`~uas_sep_env.stages.plan.StagePlan`
when it compiles: a threat model first in the plan, then the safety filters that follow it
unbroken, run inside the pass; the rest of the plan runs after it, in torch."""

from __future__ import annotations

from typing import Any

from uas_sep_env.simulator.sensing_filter import SensingFilter, SensingPlan
from uas_sep_env.simulator.sensing_threat import AircraftThreat, SensingThreat

from .base import ActionStage, ObservationStage, Stage

__all__ = ["threat_of", "filter_of", "plan_of"]


def _vouches(stage: Stage, form: str) -> bool:
    """The class that defines the stage's ``transform`` (``assess``) also defines its sensing
    ``form`` (a subclass that changes the transform does not inherit the sensing form)."""
    method = "assess" if isinstance(stage, ActionStage) else "transform"
    for cls in type(stage).__mro__:
        if method in cls.__dict__:
            return form in cls.__dict__
    return False


def threat_of(stage: Stage, airspace: Any | None) -> SensingThreat | AircraftThreat | None:
    """``stage``'s sensing form for ``airspace`` (its rows, its dtype), or ``None`` where it
    has none or the simulator cannot apply one (not the fused CPU kernel). A per-aircraft
    model's form (:class:`~uas_sep_env.simulator.sensing_threat.AircraftThreat`) may publish Remote ID
    quantities (the plan asks for them after the pass); the others publish nothing."""
    if (airspace is None or getattr(airspace, "kernel", None) != "fused" or not isinstance(stage, ObservationStage)
            or not _vouches(stage, "sensing_threat")):
        return None
    form = stage.sensing_threat(airspace.num_envs, airspace.dtype)
    return form if isinstance(form, AircraftThreat) or not stage.broadcast_fields else None


def filter_of(stage: Stage, airspace: Any | None) -> SensingFilter | None:
    """``stage``'s sensing-filter form for ``airspace``, or ``None`` where it has none or the
    simulator cannot apply one."""
    if (airspace is None or getattr(airspace, "kernel", None) != "fused"
            or getattr(stage, "broadcast_fields", ()) or not _vouches(stage, "sensing_filter")):
        return None
    return stage.sensing_filter(airspace.num_envs, airspace.dtype)


def plan_of(previous: SensingPlan | None, threat: SensingThreat | AircraftThreat | None,
            filters: list[SensingFilter]) -> SensingPlan:
    """The plan of ``threat`` then ``filters``: ``previous`` itself while its parts are the
    same objects (the stages' cached forms; then matching it is an identity check)."""
    if (previous is not None and previous.threat is threat and len(previous.filters) == len(filters)
            and all(a is b for a, b in zip(previous.filters, filters, strict=True))):
        return previous
    return SensingPlan(threat, tuple(filters))
