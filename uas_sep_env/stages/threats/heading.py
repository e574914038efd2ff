"""``"heading"``: per-aircraft heading errors (the paper assumes heading exact)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from uas_sep_env.bounds import PAPER_BOUNDS, GNSSBounds
from uas_sep_env.filters.barrier import barrier_xy
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.simulator import aircraft_kernel
from uas_sep_env.validation import check_choice

from ..base import Margins
from ..context import StageContext
from ..registry import register_stage
from ._aircraft import AircraftErrorStage, PassState, check_physical, row_value, wrap_angle

__all__ = ["HeadingError", "HEADING_MODES", "DEFAULT_KAPPA_HEADING_RAD"]

HEADING_MODES: tuple[str, ...] = ("bias", "hide_danger")

DEFAULT_KAPPA_HEADING_RAD: float = 0.35
"""``kappa_psi`` (rad, about 20 degrees) of the heading model when neither
``kappa_heading_rad`` nor ``bounds.kappa_heading_rad`` sets one (the paper's bounds keep
heading exact, ``kappa_heading_rad = 0``, which would make the model the identity)."""


@register_stage("heading", example={"R": 0.5, "kappa_heading_rad": 0.5, "mode": "hide_danger"})
class HeadingError(AircraftErrorStage):
    """Each aircraft's velocity vector is rotated by its heading error ``dpsi_j``, with
    ``|dpsi_j| <= R kappa_psi`` (**the declared bound**), the same in every observer's slot
    for ``j`` and in ``j``'s own row; speeds and positions are untouched (headings stay in
    ``[-pi, pi]``, so the observation bounds do not widen).

    * ``mode="bias"``: ``dpsi_j`` uniform in ``[-R kappa_psi, R kappa_psi]``, fixed per
      episode (a miscalibrated or spoofed course);
    * ``mode="hide_danger"``: an attacker who can touch heading (per aircraft, each step)
      turns ``j`` by ``+/- R kappa_psi``, choosing the sign that maximises the lowest barrier
      ``h = |r|^2 - D^2 + alpha r.(v_i d_i - v_j d_j)`` over the observers that see ``j``
      (a head-on encounter then looks like a crossing, a crossing like divergence).

    Args:
        R: Intensity in [0, 1] (number or per-row tensor).
        kappa_heading_rad: ``kappa_psi`` (rad, in (0, pi]); default ``bounds.kappa_heading_rad``
            when that is > 0, else :data:`DEFAULT_KAPPA_HEADING_RAD` (0.35 rad).
        mode: ``"bias"`` or ``"hide_danger"``.
        alpha_s: Barrier weight (s, > 0) of ``"hide_danger"``.
        bounds, layout, seed: As for every stage.
    """

    needs_truth = False

    def __init__(self, R: Any, *, kappa_heading_rad: float | None = None, mode: str = "bias",
                 alpha_s: float = 5.0, bounds: GNSSBounds = PAPER_BOUNDS,
                 layout: ObservationLayout | None = None, seed: int | None = None) -> None:
        super().__init__(R, bounds=bounds, layout=layout, seed=seed)
        if kappa_heading_rad is None:
            kappa_heading_rad = self.bounds.kappa_heading_rad
            if kappa_heading_rad <= 0:  # the paper's bounds: heading exact
                kappa_heading_rad = DEFAULT_KAPPA_HEADING_RAD
        self.kappa_heading_rad = check_physical(kappa_heading_rad, "kappa_heading_rad", 0.0, torch.pi,
                                                "rad", low_open=True)
        self.mode = check_choice(mode, "mode", HEADING_MODES)
        self.alpha_s = check_physical(alpha_s, "alpha_s", 0.0, 1e4, "s", low_open=True)
        self._record(R=self.R, kappa_heading_rad=self.kappa_heading_rad, mode=self.mode,
                     alpha_s=self.alpha_s, bounds=self.bounds)
        self.bias: torch.Tensor | None = None  # (B, N) rad

    def margins(self) -> Margins:
        return Margins()  # headings are wrapped to [-pi, pi]; nothing else moves

    def runs_in_pass(self) -> bool:
        return self.mode == "bias"  # hide_danger chooses from the pairs the pass writes

    def _pass_allocate(self, rows: int, aircraft: int, dtype: np.dtype) -> PassState:
        state = PassState(rows, aircraft, dtype, shows_velocity=True, shifts_position=False)
        state.arrays["bias"] = np.zeros((rows, aircraft), dtype)
        return state

    def _pass_kernel(self, ctx: StageContext, state: PassState, restart: np.ndarray, moving: np.ndarray,
                     step: np.ndarray) -> None:
        assert self.mode == "bias" and state.truth is not None  # hide_danger reads the rows (runs_in_pass)
        self._restart_into(ctx, state, restart)
        _, speed, heading, active = state.truth
        aircraft_kernel.heading_rows(state.arrays["bias"], restart, moving, step, state.last_step, active,
                                     (speed, heading), state.errors)

    def heading_bound(self, ctx: StageContext) -> Any:
        """``R kappa_psi`` as a number or ``(B, 1)``."""
        return row_value(self.R, ctx) * self.kappa_heading_rad

    def _allocate(self, ctx: StageContext) -> None:
        self.bias = ctx.observation.new_zeros(ctx.batch, ctx.num_aircraft)

    def _restart(self, rows: torch.Tensor, ctx: StageContext) -> None:
        assert self.bias is not None
        fresh = (2.0 * self.draw_uniform(ctx, 0) - 1.0) * self.heading_bound(ctx)
        self.bias = self.masked(rows, fresh, self.bias)

    def errors(self, ctx: StageContext) -> dict[str, torch.Tensor]:
        assert self.bias is not None
        if self.mode == "bias":
            return {"heading_error": self.bias}
        return {"heading_error": self._hide_danger(ctx)}

    def _hide_danger(self, ctx: StageContext) -> torch.Tensor:
        ids = ctx.require_ids(type(self).__name__)
        pairs = ctx.pairs()
        b, n = ctx.batch, ctx.num_aircraft
        bound = self.heading_bound(ctx)
        bound = bound.expand(b, n) if isinstance(bound, torch.Tensor) else ctx.observation.new_full((b, n), bound)
        j_flat = pairs.group * n + ids.reshape(b * n, -1)[pairs.row, pairs.slot].to(torch.long)
        amount = bound.reshape(-1).index_select(0, j_flat)
        # float64 throughout: the choice must not depend on the batch size (CPU trigonometry
        # kernels differ in the last bit between vector body and scalar tail)
        own = pairs.own_heading.double()
        ci, si = torch.cos(own), torch.sin(own)
        worst = []
        for sign in (-1.0, 1.0):
            heading = wrap_angle(pairs.heading.double() + sign * amount.double())
            wx = pairs.own_speed.double() * ci - pairs.speed.double() * torch.cos(heading)
            wy = pairs.own_speed.double() * si - pairs.speed.double() * torch.sin(heading)
            h = barrier_xy(pairs.r_east.double(), pairs.r_north.double(), wx, wy, self.alpha_s)
            lowest = h.new_full((b * n,), float("inf")).scatter_reduce(0, j_flat, h, "amin")
            worst.append(lowest)
        sign = torch.where(worst[0] > worst[1], -1.0, 1.0).to(bound.dtype)
        return sign.reshape(b, n) * bound
