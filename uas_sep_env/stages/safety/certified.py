"""``"certified"``: an action filter whose certificate holds over the whole uncertainty set."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from uas_sep_env.bounds import PAPER_BOUNDS, GNSSBounds
from uas_sep_env.constants import NMAC_DISTANCE_M, SPEED_STEP_MPS
from uas_sep_env.filters import plan_kernel
from uas_sep_env.filters.certified import INTRUDER_MODELS, certified_assessment
from uas_sep_env.filters.fused import per_row
from uas_sep_env.filters.params import check_parameter
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.simulator.sensing_filter import COEFFICIENTS, CertificateSettings, SensingFilter
from uas_sep_env.validation import check_choice, check_int, check_number

from .._sensing_cache import cached_form
from ..base import ActionStage, Assessment
from ..context import StageContext
from ..registry import register_stage
from ._bounds import AIRCRAFT_BOUNDS, aircraft_bounds
from .predictive import PredictiveSafetyFilter, largest_slack

__all__ = ["FALLBACKS", "CertifiedSafetyFilter"]

FALLBACKS: tuple[str, ...] = ("nominal", "least_violating", "predictive")
"""What an uncertified aircraft flies: the policy's code, the largest bound's, or the
predictive recovery filter's choice."""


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
    certified the aircraft is **uncertified** and ``fallback`` decides: ``"nominal"`` applies
    the policy's code, ``"least_violating"`` the code with the largest lower bound, and
    ``"predictive"`` hands the aircraft to a recovery filter, the predictive filter
    (:class:`~uas_sep_env.stages.safety.predictive.PredictiveSafetyFilter` at
    ``fallback_R_max``, the same horizon, bounds and aircraft bounds, its other defaults),
    which decides its code as it would alone (a simplex architecture: the certificate where
    one exists, the recovery filter's prediction, without a guarantee, where none does).

    Reports (``report_key = "certified"``): nominal and filtered codes, overridden,
    infeasible (no code passes: uncertified, and with ``fallback="predictive"`` none cleared
    by the predictive filter either), ``slack`` per code (m: the largest lower bound of its
    plans minus ``separation_m``; for an uncertified aircraft under ``fallback="predictive"``
    the predictive filter's slack, which decides there), ``best_slack_m`` (the largest of
    the three) and ``uncertified`` (1.0 where no code is certified, else 0.0; inactive
    aircraft 0.0).

    Args:
        R_max: Assumed degradation bound in [0, 1] (number or per-row tensor): the truth is
            assumed within ``R_max kappa`` of the observation, componentwise.
        horizon_s: Horizon ``H`` in whole seconds, 1..120 (default 30).
        separation_m: Separation to certify (m, > 0; default ``D_safe`` = 100).
        intruder_model: ``"constant_velocity"`` (default) or ``"one_change"`` (the intruder
            may also change its speed by one action at the decision time, then holds it: the
            model under which a certified step is NMAC-free in the environment whatever the
            other aircraft command; see the docs).
        fallback: With no code certified, ``"nominal"`` (default: the policy's code),
            ``"least_violating"`` (the largest lower bound) or ``"predictive"`` (the
            predictive filter decides); either way the decision is reported uncertified
            (docs/filters.md gives the measured trade-off).
        fallback_R_max: The predictive recovery filter's ``R_max`` in [0, 1] (default 0.7,
            the package's predictive configuration); only with ``fallback="predictive"``.
        bounds: ``kappa`` (headings must be exact: ``kappa_heading_rad = 0``).
        aircraft_bounds: ``"uniform"``, ``"accuracy"`` or ``"fix_age"`` (per-aircraft bounds
            from the broadcast accuracy or fix age, capped at ``R_max``; see :mod:`._bounds`).
        layout, seed: As for every stage (deterministic: ``seed`` unused).
    """

    report_key = "certified"
    extra_fields = ("best_slack_m", "uncertified")

    def __init__(self, R_max: Any, *, horizon_s: int = 30, separation_m: float = NMAC_DISTANCE_M,
                 intruder_model: str = "constant_velocity", fallback: str = "nominal",
                 fallback_R_max: Any = 0.7, bounds: GNSSBounds = PAPER_BOUNDS, aircraft_bounds: str = "uniform",
                 layout: ObservationLayout | None = None, seed: int | None = None) -> None:
        super().__init__(layout, seed)
        self.R_max = check_parameter(R_max, "R_max", "unit")
        self.horizon_s = check_int(horizon_s, "horizon_s", 1, 120)
        self.separation_m = check_number(separation_m, "separation_m", 0.0, 10_000.0, low_open=True)
        self.intruder_model = check_choice(intruder_model, "intruder_model", INTRUDER_MODELS)
        self.fallback = check_choice(fallback, "fallback", FALLBACKS)
        self.fallback_R_max = check_parameter(fallback_R_max, "fallback_R_max", "unit")
        self.bounds = GNSSBounds.coerce(bounds)
        if self.bounds.kappa_heading_rad != 0:
            raise ValueError(f"bounds.kappa_heading_rad must be 0 for the certified filter (it assumes exact "
                             f"headings), got {self.bounds.kappa_heading_rad}")
        self.aircraft_bounds = check_choice(aircraft_bounds, "aircraft_bounds", AIRCRAFT_BOUNDS)
        self._record(R_max=self.R_max, horizon_s=self.horizon_s, separation_m=self.separation_m,
                     intruder_model=self.intruder_model, fallback=self.fallback, bounds=self.bounds,
                     aircraft_bounds=self.aircraft_bounds,
                     **({"fallback_R_max": self.fallback_R_max} if self.fallback == "predictive" else {}))
        self._recovery = (PredictiveSafetyFilter(self.fallback_R_max, horizon_s=self.horizon_s, bounds=self.bounds,
                                                 aircraft_bounds=self.aircraft_bounds)
                          if self.fallback == "predictive" else None)

    @property
    def code_fallback(self) -> str:
        # the recovery filter's slack stands in the uncertified rows; it decides by its own rule
        return "least_violating" if self.fallback == "predictive" else self.fallback

    def assess(self, ctx: StageContext) -> Assessment:
        own, intruder = aircraft_bounds(ctx, self.R_max, self.bounds, self.aircraft_bounds)
        pairs = ctx.pairs()
        result = certified_assessment(pairs, self.R_max, horizon_s=self.horizon_s, bounds=self.bounds,
                                      d_safe_m=self.separation_m, intruder_model=self.intruder_model,
                                      own_R_max=own, intruder_R_max=intruder)
        slack = pairs.dense_rows(result.slack.to(ctx.observation.dtype))
        uncertified = _uncertified(slack, ctx.active)
        if self._recovery is not None and bool(uncertified.any()):
            self._recovery.layout = self.layout
            recovery = self._recovery.assess(ctx.with_owners(uncertified)).slack
            slack = torch.where(uncertified.unsqueeze(-1), recovery.to(slack.dtype), slack)
        return _with_reports(slack, uncertified)

    def pass_assessment(self, slack: torch.Tensor, least: torch.Tensor, active: torch.Tensor) -> Assessment:
        return _with_reports(slack, _uncertified(slack, active))

    def sensing_filter(self, num_rows: int, dtype: torch.dtype) -> SensingFilter | None:
        """The sensing pass keeps each kept pair as its row shows it, with its error radii,
        and bounds the plans after its last row (:mod:`uas_sep_env.simulator.sensing_filter`,
        kind ``"certified"``): one bound per batch row (``aircraft_bounds="uniform"``), not
        with the predictive recovery filter (it assesses the uncertified aircraft after the
        step)."""
        if self.fallback == "predictive" or self.aircraft_bounds != "uniform" or not plan_kernel.AVAILABLE:
            return None
        change = SPEED_STEP_MPS if self.intruder_model == "one_change" else 0.0
        settings = CertificateSettings(self.horizon_s, float(self.separation_m), float(self.bounds.kappa_pos_m),
                                       float(self.bounds.kappa_speed_mps), change)

        def build() -> SensingFilter:
            rates = np.zeros((len(COEFFICIENTS), num_rows), per_row(0.0, "R_max", 1, dtype).dtype)
            rates[0] = per_row(self.R_max, "R_max", num_rows, dtype)
            return SensingFilter("certified", rates, self, settings)

        return cached_form(self, "_sensing_filter", (self.R_max,), (settings,), num_rows, dtype, build)


def _uncertified(slack: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
    """``(B, N)`` bool: active aircraft none of whose three codes' slacks ``(B, N, 3)`` is
    ``>= 0`` (NaN is not; elementwise on the three columns, half the cost of ``any(-1)``)."""
    certified = slack >= 0
    return active & ~(certified[..., 0] | certified[..., 1] | certified[..., 2])


def _with_reports(slack: torch.Tensor, uncertified: torch.Tensor) -> Assessment:
    """The certified filter's assessment: its ``(B, N, 3)`` slack with ``best_slack_m`` (the
    largest) and ``uncertified`` (1.0 where no code is certified)."""
    return Assessment(slack, {"best_slack_m": largest_slack(slack), "uncertified": uncertified.to(slack.dtype)})
