"""``"action"``: the discrete-time CBF action filter (seed paper, Algorithm 1)."""

from __future__ import annotations

from typing import Any

import torch

from uas_sep_env.bounds import PAPER_BOUNDS, GNSSBounds
from uas_sep_env.filters.cbf import cbf_assessment
from uas_sep_env.filters.params import check_parameter
from uas_sep_env.filters.worst_case import SOLVERS
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.simulator.sensing_filter import SensingFilter
from uas_sep_env.validation import check_choice

from ..base import ActionStage, Assessment
from ..context import StageContext
from ..registry import register_stage
from ._bounds import AIRCRAFT_BOUNDS, aircraft_bounds
from ._sensing import paper_sensing_filter

__all__ = ["CBFSafetyFilter"]


@register_stage("action", example={"R_max": 0.5})  # formerly "cbf": registry.RENAMED_FILTERS
class CBFSafetyFilter(ActionStage):
    """DT-CBF action filter (Algorithm 1, all intruders in view): at the worst-case state
    ``s*`` over ``U(o, R_max)``, action ``a`` is safe when ``h(f(s*, a)) >= (1 - gamma) h(s*)``
    for every intruder, with the one-second prediction of :mod:`uas_sep_env.filters.cbf`
    (own speed ``clip(v*_i + 2.57 a, 7.5, 36)``, intruders at constant velocity). The safe
    action closest to the policy's is applied; with none safe, the least-violating one.

    Reports (``report_key = "cbf"``): nominal and filtered codes, overridden, infeasible,
    and ``min_barrier`` -- the lowest worst-case barrier over intruders (m^2, ``inf`` with
    none in view).

    Args:
        R_max: Assumed degradation bound in [0, 1]; number or per-row tensor.
        alpha_s: Barrier weight in s (> 0).
        gamma: Barrier decay rate in the open interval (0, 1).
        solver: ``"paper"`` or ``"exact"`` worst-case state.
        bounds: ``kappa`` (``kappa_heading_rad > 0``: heading uncertainty too).
        aircraft_bounds: ``"uniform"``, ``"accuracy"`` or ``"fix_age"`` (per-aircraft bounds
            from the broadcast accuracy or fix age, capped at ``R_max``; see :mod:`._bounds`).
        layout: Observation layout.
        seed: Unused (deterministic).
    """

    report_key = "cbf"
    extra_fields = ("min_barrier",)
    fallback = "least_violating"

    def __init__(self, R_max: Any, *, alpha_s: Any = 5.0, gamma: Any = 0.2, solver: str = "paper",
                 bounds: GNSSBounds = PAPER_BOUNDS, aircraft_bounds: str = "uniform",
                 layout: ObservationLayout | None = None, seed: int | None = None) -> None:
        super().__init__(layout, seed)
        self.R_max = check_parameter(R_max, "R_max", "unit")
        self.alpha_s = check_parameter(alpha_s, "alpha_s", "positive")
        self.gamma = check_parameter(gamma, "gamma", "open_unit")
        self.solver = check_choice(solver, "solver", SOLVERS)
        self.bounds = GNSSBounds.coerce(bounds)
        self.aircraft_bounds = check_choice(aircraft_bounds, "aircraft_bounds", AIRCRAFT_BOUNDS)
        self._record(R_max=self.R_max, alpha_s=self.alpha_s, gamma=self.gamma, solver=self.solver,
                     bounds=self.bounds, aircraft_bounds=self.aircraft_bounds)

    def assess(self, ctx: StageContext) -> Assessment:
        own, intruder = aircraft_bounds(ctx, self.R_max, self.bounds, self.aircraft_bounds)
        slack, min_barrier, _ = cbf_assessment(
            ctx.layout, ctx.observation, self.R_max, bounds=self.bounds, alpha_s=self.alpha_s,
            gamma=self.gamma, solver=self.solver, active=ctx.active, index=ctx.slot_index,
            own_R_max=own, intruder_R_max=intruder)
        return Assessment(slack, {"min_barrier": min_barrier})

    def sensing_filter(self, num_rows: int, dtype: torch.dtype) -> SensingFilter | None:
        return paper_sensing_filter(self, "action", self.gamma, num_rows, dtype)
