"""``"predictive"`` and ``"predictive_row"``: a predictive action filter (closest approach over
a horizon at the worst-case state), and its right-of-way variant."""

from __future__ import annotations

from typing import Any

import torch

from uas_sep_env.bounds import PAPER_BOUNDS, GNSSBounds
from uas_sep_env.constants import NMAC_DISTANCE_M
from uas_sep_env.filters import plan_kernel
from uas_sep_env.filters.fused import KERNELS
from uas_sep_env.filters.params import check_parameter
from uas_sep_env.filters.predictive import BACKUPS, predictive_assessment
from uas_sep_env.filters.worst_case import SOLVERS
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.simulator.sensing_filter import PlanSettings, SensingFilter
from uas_sep_env.validation import check_choice, check_int, check_number

from ..base import ActionStage, Assessment
from ..context import StageContext
from ..registry import register_stage
from ._bounds import AIRCRAFT_BOUNDS, aircraft_bounds
from ._sensing import paper_sensing_filter

__all__ = ["PredictiveSafetyFilter", "RightOfWayPredictiveFilter"]


@register_stage("predictive", example={"R_max": 0.5, "horizon_s": 20})
class PredictiveSafetyFilter(ActionStage):
    """Keep the policy's command unless it leaves no way to keep ``separation_m`` from every
    intruder over the next ``horizon_s`` seconds, predicted at the worst-case state ``s*``
    over ``U(o, R_max)`` with intruders at constant velocity: the command for one second,
    then the best backup command held (see :mod:`uas_sep_env.filters.predictive`).

    A code is *certified* when some backup keeps its closest approach to every intruder in
    view at ``separation_m`` or more over the horizon. The policy's code is kept when
    certified, else the closest certified code is applied; with no code certified,
    ``fallback`` decides: ``"least_violating"`` (default) applies the code whose best
    closest approach is largest, ``"nominal"`` keeps the policy's. Unlike Algorithm 1's
    one-step barrier condition, a deceleration that only postpones a conflict is not "safe"
    here, and a command the policy will undo next second is not vetoed for the conflict it
    would cause if held; so the filter does not push both aircraft of a crossing into
    decelerating in lockstep. ``separation_m`` above the NMAC distance is a well-clear margin
    for what the worst case cannot see (a true degradation beyond ``R_max``).

    Reports (``report_key = "predictive"``): nominal and filtered codes, overridden,
    infeasible (no code certified), ``slack`` per code (m) and ``best_slack_m`` (the largest).

    Args:
        R_max: Assumed degradation bound in [0, 1] (0: predict from the observation itself).
        horizon_s: Prediction horizon H in whole seconds, 1..120 (default 30).
        separation_m: Required predicted separation (m, > 0; default 200, twice the NMAC
            distance).
        backup: ``"best"`` (default: the best of the three codes after the first second) or
            ``"hold_action"`` (the candidate held for the whole horizon).
        fallback: ``"least_violating"`` (default) or ``"nominal"`` when no code is certified.
        alpha_s, solver, bounds: The worst-case state's barrier weight, solver and ``kappa``
            (:func:`~uas_sep_env.filters.worst_case.worst_case_state`).
        aircraft_bounds: ``"uniform"``, ``"accuracy"`` or ``"fix_age"`` (per-aircraft bounds
            from the broadcast accuracy or fix age, capped at ``R_max``; see :mod:`._bounds`).
        kernel: ``"auto"`` (default: the compiled kernel on the CPU), ``"torch"`` (the
            reference) or ``"fused"`` (:func:`~uas_sep_env.filters.predictive.predictive_assessment`).
        layout, seed: As for every stage (deterministic: ``seed`` unused).
    """

    report_key = "predictive"
    extra_fields = ("best_slack_m",)
    right_of_way = False

    def __init__(self, R_max: Any, *, horizon_s: int = 30, separation_m: float = 2.0 * NMAC_DISTANCE_M,
                 backup: str = "best", fallback: str = "least_violating", alpha_s: Any = 5.0, solver: str = "paper",
                 bounds: GNSSBounds = PAPER_BOUNDS, aircraft_bounds: str = "uniform",
                 kernel: str = "auto", layout: ObservationLayout | None = None, seed: int | None = None) -> None:
        super().__init__(layout, seed)
        self.R_max = check_parameter(R_max, "R_max", "unit")
        self.kernel = check_choice(kernel, "kernel", KERNELS)
        self.horizon_s = check_int(horizon_s, "horizon_s", 1, 120)
        self.separation_m = check_number(separation_m, "separation_m", 0.0, 10_000.0, low_open=True)
        self.backup = check_choice(backup, "backup", BACKUPS)
        self.fallback = check_choice(fallback, "fallback", ("nominal", "least_violating"))
        self.alpha_s = check_parameter(alpha_s, "alpha_s", "positive")
        self.solver = check_choice(solver, "solver", SOLVERS)
        self.bounds = GNSSBounds.coerce(bounds)
        self.aircraft_bounds = check_choice(aircraft_bounds, "aircraft_bounds", AIRCRAFT_BOUNDS)
        self._record(R_max=self.R_max, horizon_s=self.horizon_s, separation_m=self.separation_m,
                     backup=self.backup, fallback=self.fallback, alpha_s=self.alpha_s, solver=self.solver,
                     bounds=self.bounds, aircraft_bounds=self.aircraft_bounds,
                     **({"kernel": self.kernel} if self.kernel != "auto" else {}))

    def assess(self, ctx: StageContext) -> Assessment:
        own, intruder = aircraft_bounds(ctx, self.R_max, self.bounds, self.aircraft_bounds)
        slack = predictive_assessment(
            ctx.layout, ctx.observation, self.R_max, horizon_s=self.horizon_s, d_safe_m=self.separation_m,
            bounds=self.bounds, alpha_s=self.alpha_s, solver=self.solver, backup=self.backup,
            right_of_way=self.right_of_way, pairs=ctx.pairs() if self.right_of_way else None,
            index=ctx.slot_index, own_R_max=own, intruder_R_max=intruder, kernel=self.kernel)
        return _with_best_slack(slack)

    def pass_assessment(self, slack: torch.Tensor, least: torch.Tensor, active: torch.Tensor) -> Assessment:
        return _with_best_slack(slack)  # this form leaves no barrier (``least`` is +inf)

    def sensing_filter(self, num_rows: int, dtype: torch.dtype) -> SensingFilter | None:
        """The sensing pass keeps each kept pair's paper worst case and runs the plan kernel
        after its last row (:mod:`uas_sep_env.simulator.sensing_filter`, kind ``"predictive"``): the
        paper solver with one bound per batch row, the compiled kernel allowed, every pair
        constraining (not the right-of-way variant)."""
        if self.right_of_way or self.kernel == "torch" or not plan_kernel.AVAILABLE:
            return None
        plans = PlanSettings(self.horizon_s, float(self.separation_m), self.backup == "best")
        return paper_sensing_filter(self, "predictive", None, num_rows, dtype, plans)


def _with_best_slack(slack: torch.Tensor) -> Assessment:
    """The filter's assessment of its ``(B, N, 3)`` slack: with ``best_slack_m``, the largest."""
    return Assessment(slack, {"best_slack_m": largest_slack(slack)})


def largest_slack(slack: torch.Tensor) -> torch.Tensor:
    """``(..., N)`` largest of the three codes' slacks ``(..., N, 3)`` (NaN if one is NaN, as
    ``amax``; two elementwise maxima cost half of ``amax`` over a last dimension of 3)."""
    s0, s1, s2 = slack.unbind(-1)
    return torch.maximum(torch.maximum(s0, s1), s2)


@register_stage("predictive_row", example={"R_max": 0.5, "horizon_s": 20})
class RightOfWayPredictiveFilter(PredictiveSafetyFilter):
    """:class:`PredictiveSafetyFilter` in which a pair constrains only its give-way aircraft
    (the intruder on the right has the right of way; the follower gives way in trail; both
    give way head-on; :func:`uas_sep_env.filters.predictive.give_way`). Reports under
    ``report_key = "predictive_row"``. Arguments as for :class:`PredictiveSafetyFilter`."""

    report_key = "predictive_row"
    right_of_way = True
