"""``"dropout"``: loss of GNSS fix (hold the last fix, or dead-reckon), per aircraft."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from uas_sep_env.bounds import PAPER_BOUNDS, GNSSBounds
from uas_sep_env.constants import MAX_SPEED_MPS
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.simulator import aircraft_kernel
from uas_sep_env.validation import check_choice

from ..base import Margins
from ..context import StageContext
from ..registry import register_stage
from ._aircraft import AircraftErrorStage, PassState, check_physical, clip_norm, row_array, row_value

__all__ = ["Dropout", "DROPOUT_MODES"]

DROPOUT_MODES: tuple[str, ...] = ("hold", "dead_reckon")


@register_stage("dropout", example={"R": 0.5, "rate_per_s": 0.05, "outage_s": 15.0})
class Dropout(AircraftErrorStage):
    """Receivers lose the fix. Each flying aircraft with a fix loses it in a second with
    probability ``1 - exp(-lambda)``, ``lambda = rate_per_s + zone_rate_per_s I(p)`` (``I``:
    the zone intensity at its true position, :mod:`uas_sep_env.zones`); the outage lasts
    ``outage_s`` seconds. During an outage the aircraft's estimate, which it broadcasts and
    navigates on, is

    * ``mode="hold"``: the last fix ``p(t_f)`` and its velocity ``v(t_f)`` (stale);
    * ``mode="dead_reckon"``: ``p(t_f) + v(t_f) (t - t_f)`` (error grows on turns and
      speed changes), velocity ``v(t_f)``;

    so its error is ``e = estimate - p(t)``, reported clipped to the **declared bound**
    ``|e|_inf <= R kappa_p`` (past it the receiver's integrity monitor would flag the
    position, and the model stops the error growing), and its velocity error to a norm of
    ``R kappa_v``. The age of the fix, ``t - t_f`` (0 with a fix), is published as the
    Remote ID quantity ``fix_age_s`` (``broadcast()``, readable by filters), with the accuracy
    the receiver can vouch for, ``accuracy_m = min(R kappa_p, c v_max age)`` (``c = 1`` when
    holding: the aircraft flew at most ``v_max age`` since its fix; ``c = 2`` when
    dead-reckoning: the velocity may have changed by up to ``2 v_max``), 0 with a fix.

    Args:
        R: Intensity in [0, 1] (number or per-row tensor): the error bound's scale.
        rate_per_s: Background fix-loss rate (1/s, in [0, 10]; default 1/120).
        zone_rate_per_s: Extra loss rate per unit zone intensity (1/s, in [0, 10]; default 0.2).
        outage_s: Outage length (s, in (0, 3600]; default 20).
        mode: ``"hold"`` or ``"dead_reckon"``.
        bounds, layout, seed: As for every stage.
    """

    broadcast_fields = ("fix_age_s", "accuracy_m")

    def __init__(self, R: Any, *, rate_per_s: float = 1.0 / 120.0, zone_rate_per_s: float = 0.2,
                 outage_s: float = 20.0, mode: str = "hold", bounds: GNSSBounds = PAPER_BOUNDS,
                 layout: ObservationLayout | None = None, seed: int | None = None) -> None:
        super().__init__(R, bounds=bounds, layout=layout, seed=seed)
        self.rate_per_s = check_physical(rate_per_s, "rate_per_s", 0.0, 10.0, "1/s")
        self.zone_rate_per_s = check_physical(zone_rate_per_s, "zone_rate_per_s", 0.0, 10.0, "1/s")
        self.outage_s = check_physical(outage_s, "outage_s", 0.0, 3600.0, "s", low_open=True)
        self.mode = check_choice(mode, "mode", DROPOUT_MODES)
        self._record(R=self.R, rate_per_s=self.rate_per_s, zone_rate_per_s=self.zone_rate_per_s,
                     outage_s=self.outage_s, mode=self.mode, bounds=self.bounds)
        self.fix_position: torch.Tensor | None = None  # (B, N, 2) m, the last fix
        self.fix_velocity: torch.Tensor | None = None  # (B, N, 2) m/s
        self.age: torch.Tensor | None = None           # (B, N) s since the last fix

    def margins(self) -> Margins:
        return Margins(position_m=2.0 * self.R_max * self.bounds.kappa_pos_m,
                       speed_mps=self.R_max * self.bounds.kappa_speed_mps)

    @staticmethod
    def _truth(ctx: StageContext) -> tuple[torch.Tensor, torch.Tensor]:
        truth = ctx.require_truth("dropout")
        p = truth.position_m.to(ctx.device, ctx.observation.dtype)
        speed = truth.speed_mps.to(ctx.device, ctx.observation.dtype)
        heading = truth.heading_rad.to(ctx.device, ctx.observation.dtype)
        heading64 = heading.double()  # float64 trigonometry (see apply_aircraft_errors)
        v = torch.stack([speed * torch.cos(heading64).to(speed.dtype),
                         speed * torch.sin(heading64).to(speed.dtype)], -1)
        return p, v

    def _allocate(self, ctx: StageContext) -> None:
        b, n = ctx.batch, ctx.num_aircraft
        self.fix_position = ctx.observation.new_zeros(b, n, 2)
        self.fix_velocity = ctx.observation.new_zeros(b, n, 2)
        self.age = ctx.observation.new_zeros(b, n)

    def _restart(self, rows: torch.Tensor, ctx: StageContext) -> None:
        assert self.fix_position is not None and self.fix_velocity is not None and self.age is not None
        p, v = self._truth(ctx)
        self.fix_position = self.masked(rows, p, self.fix_position)
        self.fix_velocity = self.masked(rows, v, self.fix_velocity)
        self.age = self.masked(rows, torch.zeros_like(self.age), self.age)

    def _advance(self, rows: torch.Tensor, dt_s: torch.Tensor, ctx: StageContext) -> None:
        assert self.fix_position is not None and self.fix_velocity is not None and self.age is not None
        assert ctx.step is not None
        p, v = self._truth(ctx)
        rate = self.rate_per_s + torch.zeros_like(self.age)
        zones = self.zone_intensity(ctx) if self.zone_rate_per_s > 0 else None
        if zones is not None:
            rate = rate + self.zone_rate_per_s * zones
        dt = dt_s.view(-1, 1)
        lose = self.draw_uniform(ctx, ctx.step.view(-1, 1)).double() < -torch.expm1(-(rate * dt).double())
        in_outage = self.age > 0
        age = torch.where(in_outage, self.age + dt, torch.where(lose & ctx.active, dt, 0.0 * dt))
        age = torch.where(age > self.outage_s, 0.0 * age, age)  # the fix returns
        fresh = age == 0
        # With a fix (or not flying) the estimate follows the truth; at the outage's first
        # second the last fix is the previous second's truth (kept in fix_position).
        self.fix_position = self.masked(rows, torch.where(fresh.unsqueeze(-1), p, self.fix_position),
                                        self.fix_position)
        self.fix_velocity = self.masked(rows, torch.where(fresh.unsqueeze(-1), v, self.fix_velocity),
                                        self.fix_velocity)
        self.age = self.masked(rows, age, self.age)

    def errors(self, ctx: StageContext) -> dict[str, torch.Tensor]:
        assert self.fix_position is not None and self.fix_velocity is not None and self.age is not None
        p, v = self._truth(ctx)
        estimate = self.fix_position
        if self.mode == "dead_reckon":
            estimate = estimate + self.fix_velocity * self.age.unsqueeze(-1)
        out_of_fix = (self.age > 0).unsqueeze(-1)
        bound = row_value(self.R, ctx, 2) * self.bounds.kappa_pos_m
        position = torch.where(out_of_fix, torch.clamp(estimate - p, -bound, bound), 0.0 * p)
        limit = row_value(self.R, ctx, 1) * self.bounds.kappa_speed_mps
        velocity = torch.where(out_of_fix, clip_norm(self.fix_velocity - v, limit), 0.0 * v)
        return {"position_error": position, "velocity_error": velocity}

    # ------------------------------------------------------------------ in the sensing pass
    def runs_in_pass(self) -> bool:
        return True

    def _pass_allocate(self, rows: int, aircraft: int, dtype: np.dtype) -> PassState:
        # fix: position (2), velocity (2; kept from the outage's start on), speed, heading
        state = PassState(rows, aircraft, dtype, shows_velocity=True)
        state.scratch["fix"] = np.zeros((rows, aircraft, 6), dtype)
        state.arrays["age"] = np.zeros((rows, aircraft), dtype)
        self._pass_views(state)
        return state

    def _pass_views(self, state: PassState) -> None:
        fix = state.scratch["fix"]
        self.fix_position, self.fix_velocity = torch.from_numpy(fix[..., :2]), torch.from_numpy(fix[..., 2:4])
        self.age = torch.from_numpy(state.arrays["age"])

    def _pass_kernel(self, ctx: StageContext, state: PassState, restart: np.ndarray, moving: np.ndarray,
                     step: np.ndarray) -> None:
        b, dtype = ctx.batch, ctx.observation.dtype
        zones = self.zone_intensity(ctx) if self.zone_rate_per_s > 0 else None
        fix = state.scratch["fix"]
        coefficients = tuple(fix.dtype.type(x) for x in (self.rate_per_s, self.zone_rate_per_s, self.outage_s))
        aircraft_kernel.dropout_rows(
            fix, state.arrays["age"], restart, moving, step, state.last_step, ctx.episode_key.numpy(),
            self.stream_salt, np.zeros((0, 0), fix.dtype) if zones is None else zones.numpy(), coefficients,
            self.mode == "dead_reckon", row_array(self.R, self.bounds.kappa_pos_m, b, dtype),
            row_array(self.R, self.bounds.kappa_speed_mps, b, dtype),
            not isinstance(self.R, torch.Tensor), state.truth, state.errors, state.pending)
        state.show_pending()

    def broadcast(self, ctx: StageContext) -> dict[str, torch.Tensor]:
        assert self.age is not None
        growth = (1.0 if self.mode == "hold" else 2.0) * MAX_SPEED_MPS * self.age
        bound = row_value(self.R, ctx) * self.bounds.kappa_pos_m
        # min(growth, bound) in the rows' dtype (a number bound is rounded to it, as torch rounds
        # a number operand); the ages are finite, so no NaN comes from the bound's side
        accuracy = torch.minimum(growth, bound) if isinstance(bound, torch.Tensor) else growth.clamp(max=bound)
        return {"fix_age_s": self.age.clone(), "accuracy_m": accuracy}


