"""``"observation"``: the observation filter (hand the policy the worst-case state)."""

from __future__ import annotations

from typing import Any

import torch

from uas_sep_env.bounds import PAPER_BOUNDS, GNSSBounds
from uas_sep_env.filters.params import check_parameter, parameter_max
from uas_sep_env.filters.worst_case import (
    SOLVERS,
    WorstCaseState,
    filter_margins,
    worst_case_observation,
    worst_case_state,
)
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.simulator.sensing_filter import SensingFilter
from uas_sep_env.validation import check_choice

from ..base import Margins, ObservationStage
from ..context import StageContext
from ..registry import register_stage
from ._bounds import AIRCRAFT_BOUNDS, aircraft_bounds
from ._sensing import paper_sensing_filter

__all__ = ["WorstCaseObservationFilter"]


@register_stage("observation", example={"R_max": 0.5})
class WorstCaseObservationFilter(ObservationStage):
    """The observation filter: replace positions and speeds by the worst-case state's,
    ``o* = argmin_{U(o, R_max)} h`` (see :mod:`uas_sep_env.filters.worst_case`); the policy
    acts on ``o*`` unchanged (seed paper, "GNSS State Observation Filtering").

    Args:
        R_max: Assumed degradation bound in [0, 1]; number or per-row tensor.
        alpha_s: Barrier weight in s (> 0).
        solver: ``"paper"`` (closed form) or ``"exact"`` (true minimiser).
        bounds: ``kappa`` the uncertainty set is built from (``kappa_heading_rad > 0``:
            heading uncertainty too).
        aircraft_bounds: ``"uniform"`` (``R_max`` for every aircraft), ``"accuracy"`` or
            ``"fix_age"`` (per aircraft from the broadcast ``remote_id["accuracy_m"]`` or
            ``remote_id["fix_age_s"]``, capped at ``R_max``; see :mod:`._bounds`).
        layout: Observation layout.
        seed: Unused (deterministic).
    """

    role = "observation_filter"
    offers_pairs = True

    def __init__(self, R_max: Any, *, alpha_s: Any = 5.0, solver: str = "paper",
                 bounds: GNSSBounds = PAPER_BOUNDS, aircraft_bounds: str = "uniform",
                 layout: ObservationLayout | None = None, seed: int | None = None) -> None:
        super().__init__(layout, seed)
        self.R_max = check_parameter(R_max, "R_max", "unit")
        self.alpha_s = check_parameter(alpha_s, "alpha_s", "positive")
        self.solver = check_choice(solver, "solver", SOLVERS)
        self.bounds = GNSSBounds.coerce(bounds)
        self.aircraft_bounds = check_choice(aircraft_bounds, "aircraft_bounds", AIRCRAFT_BOUNDS)
        self._record(R_max=self.R_max, alpha_s=self.alpha_s, solver=self.solver, bounds=self.bounds,
                     aircraft_bounds=self.aircraft_bounds)

    def margins(self) -> Margins:
        return Margins(*filter_margins(parameter_max(self.R_max), self.bounds))

    def transform(self, ctx: StageContext) -> torch.Tensor:
        own, intruder = aircraft_bounds(ctx, self.R_max, self.bounds, self.aircraft_bounds)
        return worst_case_observation(ctx.layout, ctx.observation, self.R_max, bounds=self.bounds,
                                      alpha_s=self.alpha_s, solver=self.solver, active=ctx.active, index=ctx.slot_index,
                                      in_place=ctx.owned,
                                      own_R_max=own, intruder_R_max=intruder)

    def sensing_filter(self, num_rows: int, dtype: torch.dtype) -> SensingFilter | None:
        return paper_sensing_filter(self, "observation", None, num_rows, dtype)

    def filter(self, observation: Any, active: Any = None) -> Any:
        """``o*`` of bare rows (same as calling the stage)."""
        return self(observation, active)

    def worst_case(self, observation: Any, active: Any = None) -> WorstCaseState:
        """The worst-case state (torch tensors) of bare observation rows."""
        ctx, _, _ = self._standalone_context(observation, active, None, None)
        state = worst_case_state(self.layout, ctx.observation, self.R_max, bounds=self.bounds,
                                 alpha_s=self.alpha_s, solver=self.solver, pairs=ctx.pairs(), in_place=ctx.owned)
        return state
