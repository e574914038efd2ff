"""The paper-solver filters' sensing form (:mod:`uas_sep_env.simulator.sensing_filter`), shared by the
observation filter and the CBF filter."""

from __future__ import annotations

from typing import Any

import torch

from uas_sep_env.constants import STEP_S
from uas_sep_env.filters.fused import paper_filter_rates
from uas_sep_env.filters.worst_case import fused_covers
from uas_sep_env.simulator.sensing_filter import PlanSettings, SensingFilter

from .._sensing_cache import cached_form

__all__ = ["paper_sensing_filter"]


def paper_sensing_filter(stage: Any, kind: str, gamma: Any, num_rows: int, dtype: torch.dtype,
                         plans: PlanSettings | None = None) -> SensingFilter | None:
    """``stage``'s sensing form of ``kind`` (``"observation"``, ``"action"`` with its decay
    rate ``gamma``, or ``"predictive"`` with its ``plans``) from its ``R_max``, ``alpha_s`` and
    bounds: only the case the fused kernels cover (``fused_covers``: the paper solver, exact
    headings) with one bound per batch row (``aircraft_bounds="uniform"``); ``None`` otherwise."""
    if not fused_covers(stage.solver, stage.bounds, None, None) or stage.aircraft_bounds != "uniform":
        return None

    def build() -> SensingFilter:
        rates = paper_filter_rates(stage.R_max, stage.bounds.kappa_pos_m, stage.bounds.kappa_speed_mps,
                                   stage.alpha_s, gamma, STEP_S, num_rows, dtype)
        return SensingFilter(kind, rates, stage, plans)

    tensors = (stage.R_max, stage.alpha_s) if gamma is None else (stage.R_max, stage.alpha_s, gamma)
    return cached_form(stage, "_sensing_filter", tensors, (stage.bounds, stage.solver, plans), num_rows, dtype,
                       build)
