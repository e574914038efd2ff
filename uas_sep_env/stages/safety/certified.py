"""``"certified"``: an action filter whose certificate holds over the whole uncertainty set."""

from __future__ import annotations

from typing import Any

from uas_sep_env.bounds import PAPER_BOUNDS, GNSSBounds
from uas_sep_env.constants import NMAC_DISTANCE_M
from uas_sep_env.filters.certified import INTRUDER_MODELS, certified_assessment
from uas_sep_env.filters.params import check_parameter
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.validation import check_choice, check_int, check_number

from ..base import ActionStage, Assessment
from ..context import StageContext
from ..registry import register_stage
from ._bounds import AIRCRAFT_BOUNDS, aircraft_bounds

__all__ = ["CertifiedSafetyFilter"]


@register_stage("certified", example={"R_max": 0.5, "horizon_s": 15})
class CertifiedSafetyFilter(ActionStage):
    """Keep the policy's command only if one backup plan starting with it keeps **every**
    intruder in view at ``separation_m`` or more over the next ``horizon_s`` seconds, in
    continuous time, for **every** state in ``U(o, R_max)``, intruders at constant velocity
    or one action away from it (:mod:`uas_sep_env.filters.certified`; the theorem and its assumptions are in
    docs/filters.md, "Certified action filter").

    A code is *certified* when one of its plans (the code for one second, then decelerate,
    hold or accelerate held) has a separation lower bound of at least ``separation_m``
    against all intruders at once. The policy's code is kept when certified, else the
    closest certified code is applied (ties: the larger bound, then decelerate). With no code
    certified the aircraft is **uncertified**: the policy's code is applied
    (``fallback="nominal"``; ``"least_violating"`` applies the code with the largest lower
    bound) and the decision counts in the infeasibility rate.

    Reports (``report_key = "certified"``): nominal and filtered codes, overridden,
    infeasible (= uncertified), ``slack`` per code (m: the largest lower bound of its plans
    minus ``separation_m``), ``best_slack_m`` (the largest of the three) and ``uncertified``
    (1.0 where no code is certified, else 0.0; inactive aircraft 0.0).

    Args:
        R_max: Assumed degradation bound in [0, 1] (number or per-row tensor): the truth is
            assumed within ``R_max kappa`` of the observation, componentwise.
        horizon_s: Horizon ``H`` in whole seconds, 1..120 (default 30).
        separation_m: Separation to certify (m, > 0; default ``D_safe`` = 100).
        intruder_model: ``"constant_velocity"`` (default) or ``"one_change"`` (the intruder
            may also change its speed by one action at the decision time, then holds it: the
            model under which a certified step is NMAC-free in the environment whatever the
            other aircraft command; see the docs).
        fallback: With no code certified, ``"nominal"`` (default: the policy's code) or
            ``"least_violating"`` (the largest lower bound); either way the decision is
            reported uncertified (docs/filters.md gives the measured trade-off).
        bounds: ``kappa`` (headings must be exact: ``kappa_heading_rad = 0``).
        aircraft_bounds: ``"uniform"``, ``"accuracy"`` or ``"fix_age"`` (per-aircraft bounds
            from the broadcast accuracy or fix age, capped at ``R_max``; see :mod:`._bounds`).
        layout, seed: As for every stage (deterministic: ``seed`` unused).
    """

    report_key = "certified"
    extra_fields = ("best_slack_m", "uncertified")

    def __init__(self, R_max: Any, *, horizon_s: int = 30, separation_m: float = NMAC_DISTANCE_M,
                 intruder_model: str = "constant_velocity", fallback: str = "nominal",
                 bounds: GNSSBounds = PAPER_BOUNDS, aircraft_bounds: str = "uniform",
                 layout: ObservationLayout | None = None, seed: int | None = None) -> None:
        super().__init__(layout, seed)
        self.R_max = check_parameter(R_max, "R_max", "unit")
        self.horizon_s = check_int(horizon_s, "horizon_s", 1, 120)
        self.separation_m = check_number(separation_m, "separation_m", 0.0, 10_000.0, low_open=True)
        self.intruder_model = check_choice(intruder_model, "intruder_model", INTRUDER_MODELS)
        self.fallback = check_choice(fallback, "fallback", ("nominal", "least_violating"))
        self.bounds = GNSSBounds.coerce(bounds)
        if self.bounds.kappa_heading_rad != 0:
            raise ValueError(f"bounds.kappa_heading_rad must be 0 for the certified filter (it assumes exact "
                             f"headings), got {self.bounds.kappa_heading_rad}")
        self.aircraft_bounds = check_choice(aircraft_bounds, "aircraft_bounds", AIRCRAFT_BOUNDS)
        self._record(R_max=self.R_max, horizon_s=self.horizon_s, separation_m=self.separation_m,
                     intruder_model=self.intruder_model, fallback=self.fallback, bounds=self.bounds,
                     aircraft_bounds=self.aircraft_bounds)

    def assess(self, ctx: StageContext) -> Assessment:
        own, intruder = aircraft_bounds(ctx, self.R_max, self.bounds, self.aircraft_bounds)
        pairs = ctx.pairs()
        result = certified_assessment(pairs, self.R_max, horizon_s=self.horizon_s, bounds=self.bounds,
                                      d_safe_m=self.separation_m, intruder_model=self.intruder_model,
                                      own_R_max=own, intruder_R_max=intruder)
        slack = pairs.dense_rows(result.slack.to(ctx.observation.dtype))
        uncertified = (ctx.active & ~(slack >= 0).any(-1)).to(slack.dtype)
        return Assessment(slack, {"best_slack_m": slack.amax(-1), "uncertified": uncertified})
