"""``"spoofing"``: a subset of aircraft walked off their true positions slowly."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from uas_sep_env.bounds import PAPER_BOUNDS, GNSSBounds
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.simulator import aircraft_kernel

from ..base import Margins
from ..context import StageContext
from ..registry import register_stage
from ._aircraft import AircraftErrorStage, PassState, check_physical, row_array, row_value

__all__ = ["Spoofing"]


def _check_ids(ids: Any) -> tuple[int, ...] | None:
    if ids is None:
        return None
    if isinstance(ids, str | bytes) or not hasattr(ids, "__iter__"):
        raise TypeError(f"ids must be a sequence of flight slots (ints >= 0) or None, got {ids!r}")
    out = []
    for i in ids:
        if isinstance(i, bool) or not isinstance(i, int):
            raise TypeError(f"ids must hold ints (flight slots), got {i!r}")
        if i < 0:
            raise ValueError(f"ids must be flight slots >= 0, got {i}")
        out.append(int(i))
    if len(set(out)) != len(out):
        raise ValueError(f"ids must be distinct, got {tuple(out)}")
    return tuple(sorted(out))


@register_stage("spoofing", example={"R": 0.5, "fraction": 0.5, "rate_mps": 2.0})
class Spoofing(AircraftErrorStage):
    """A spoofer takes over the GNSS of some aircraft and walks their position off slowly,
    so that integrity checks (jumps, position-velocity consistency) stay quiet. Spoofed
    aircraft ``j`` (every observer sees the same false position, and ``j`` navigates on it)::

        e_j(t) = min(rate_mps (t - t0_j), R kappa_p) (cos theta_j, sin theta_j),

    with ``t0_j = max(onset_s, first second j flies)`` and a direction ``theta_j`` uniform per
    episode; the walk stops at the **declared bound** ``|e_j| <= R kappa_p`` (so every axis
    too, and ``|rel - rel~| <= 2 R kappa_p``). With ``spoof_velocity`` the broadcast and own
    velocity carry the walk's rate while it walks (``|u_j| = rate_mps``, a consistent
    spoof), so speeds move by at most ``rate_mps``.

    Args:
        R: Intensity in [0, 1] (number or per-row tensor): the walk's reach is ``R kappa_p``.
        rate_mps: Walk-off rate (m/s, in (0, 50]; default 1).
        ids: Flight slots spoofed (e.g. ``(0, 3)``); ``None`` (default): a random subset.
        fraction: Probability that each aircraft is spoofed when ``ids`` is ``None`` (in
            [0, 1]; default 0.25), drawn per episode and aircraft.
        onset_s: Time the walk starts (s, in [0, 86400]; default 0).
        spoof_velocity: Also shift the velocity by the walk (default True).
        bounds, layout, seed: As for every stage.
    """

    needs_truth = False

    def __init__(self, R: Any, *, rate_mps: float = 1.0, ids: Any = None, fraction: float = 0.25,
                 onset_s: float = 0.0, spoof_velocity: bool = True, bounds: GNSSBounds = PAPER_BOUNDS,
                 layout: ObservationLayout | None = None, seed: int | None = None) -> None:
        super().__init__(R, bounds=bounds, layout=layout, seed=seed)
        self.rate_mps = check_physical(rate_mps, "rate_mps", 0.0, 50.0, "m/s", low_open=True)
        self.ids = _check_ids(ids)
        self.fraction = check_physical(fraction, "fraction", 0.0, 1.0, "")
        self.onset_s = check_physical(onset_s, "onset_s", 0.0, 86_400.0, "s")
        if not isinstance(spoof_velocity, bool):
            raise TypeError(f"spoof_velocity must be a bool, got {spoof_velocity!r}")
        self.spoof_velocity = spoof_velocity
        self._record(R=self.R, rate_mps=self.rate_mps, ids=self.ids, fraction=self.fraction,
                     onset_s=self.onset_s, spoof_velocity=self.spoof_velocity, bounds=self.bounds)
        self.spoofed: torch.Tensor | None = None    # (B, N) bool
        self.direction: torch.Tensor | None = None  # (B, N, 2) unit vectors
        self.walked: torch.Tensor | None = None     # (B, N) m
        self.walking: torch.Tensor | None = None    # (B, N) bool, walked on the last step

    def margins(self) -> Margins:
        return Margins(position_m=2.0 * self.R_max * self.bounds.kappa_pos_m,
                       speed_mps=self.rate_mps if self.spoof_velocity and self.R_max > 0 else 0.0)

    def _allocate(self, ctx: StageContext) -> None:
        b, n = ctx.batch, ctx.num_aircraft
        self.spoofed = torch.zeros(b, n, dtype=torch.bool, device=ctx.device)
        self.direction = ctx.observation.new_zeros(b, n, 2)
        self.walked = ctx.observation.new_zeros(b, n)
        self.walking = torch.zeros(b, n, dtype=torch.bool, device=ctx.device)

    def _restart(self, rows: torch.Tensor, ctx: StageContext) -> None:
        assert self.spoofed is not None and self.direction is not None
        assert self.walked is not None and self.walking is not None
        n = ctx.num_aircraft
        if self.ids is not None:
            chosen = torch.zeros(ctx.batch, n, dtype=torch.bool, device=ctx.device)
            valid = [i for i in self.ids if i < n]
            chosen[:, valid] = True
        else:
            chosen = self.draw_uniform(ctx, 0) < self.fraction
        theta = 2.0 * math.pi * self.draw_uniform(ctx, 1).double()  # float64 trigonometry
        direction = torch.stack([torch.cos(theta), torch.sin(theta)], -1).to(self.direction.dtype)
        self.spoofed = self.masked(rows, chosen, self.spoofed)
        self.direction = self.masked(rows, direction, self.direction)
        self.walked = self.masked(rows, torch.zeros_like(self.walked), self.walked)
        self.walking = self.masked(rows, torch.zeros_like(self.walking), self.walking)

    # ------------------------------------------------------------------ in the sensing pass
    def _pass_allocate(self, rows: int, aircraft: int, dtype: np.dtype) -> PassState:
        state = PassState(rows, aircraft, dtype, shows_velocity=self.spoof_velocity)
        state.arrays.update(spoofed=np.zeros((rows, aircraft), bool), direction=np.zeros((rows, aircraft, 2), dtype),
                            walked=np.zeros((rows, aircraft), dtype), walking=np.zeros((rows, aircraft), bool))
        return state

    def _pass_kernel(self, ctx: StageContext, state: PassState, restart: np.ndarray, moving: np.ndarray,
                     step: np.ndarray) -> None:
        self._restart_into(ctx, state, restart)
        assert state.truth is not None
        _, speed, heading, active = state.truth
        dtype = state.arrays["walked"].dtype.type
        aircraft_kernel.spoofing_rows(
            *(state.arrays[name] for name in ("spoofed", "direction", "walked", "walking")), moving, restart, step,
            state.last_step,
            (dtype(self.rate_mps), dtype(self.onset_s)), row_array(self.R, self.bounds.kappa_pos_m, ctx.batch,
                                                                    ctx.observation.dtype),
            self.spoof_velocity, active, (speed, heading), state.errors, state.pending)
        state.show_pending()

    def _advance(self, rows: torch.Tensor, dt_s: torch.Tensor, ctx: StageContext) -> None:
        assert self.spoofed is not None and self.walked is not None and self.walking is not None
        assert ctx.step is not None
        reach = row_value(self.R, ctx) * self.bounds.kappa_pos_m
        started = (ctx.step.view(-1, 1).to(dt_s.dtype) > self.onset_s) & ctx.active & self.spoofed
        new = torch.where(started, torch.minimum(self.walked + self.rate_mps * dt_s.view(-1, 1),
                                                 reach + 0 * self.walked), self.walked)
        self.walking = self.masked(rows, new > self.walked, self.walking)
        self.walked = self.masked(rows, new, self.walked)

    def errors(self, ctx: StageContext) -> dict[str, torch.Tensor]:
        assert self.direction is not None and self.walked is not None and self.walking is not None
        out = {"position_error": self.walked.unsqueeze(-1) * self.direction}
        if self.spoof_velocity:
            out["velocity_error"] = (self.walking.to(self.direction.dtype) * self.rate_mps).unsqueeze(-1) \
                * self.direction
        return out
