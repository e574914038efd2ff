"""``"gauss_markov"``: time-correlated per-aircraft GNSS bias (first-order Gauss-Markov)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from uas_sep_env.bounds import PAPER_BOUNDS, GNSSBounds
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.rng import box_muller_of
from uas_sep_env.simulator import aircraft_kernel

from .._sensing_cache import cached_form
from ..base import Margins
from ..context import StageContext
from ..registry import register_stage
from ._aircraft import AircraftErrorStage, PassState, check_physical, clip_norm, row_array, row_value

__all__ = ["GaussMarkovBias"]


@register_stage("gauss_markov", example={"R": 0.5, "sigma_speed_mps": 1.0})
class GaussMarkovBias(AircraftErrorStage):
    """Each aircraft's GNSS position error is a first-order Gauss-Markov process per axis
    (multipath biases that drift over tens of seconds), the same for every observer::

        e_{t+dt} = phi e_t + sigma_t sqrt(1 - phi^2) w_t,   phi = exp(-dt / tau_s),
        sigma_t = R sigma_m (1 + zone_gain I(p_t)),         w_t ~ N(0, 1) per axis,

    started from the stationary law ``N(0, sigma_0^2)``, with ``I(p)`` the zone intensity at
    the aircraft's true position (:mod:`uas_sep_env.zones`; 0 without zones). The reported
    error is ``clip(e, -R kappa_p, R kappa_p)`` per axis: **the model's declared bound**
    (a receiver's protection level; with the defaults, 2 sigma), so
    ``|rel - rel~| <= 2 R kappa_p`` per axis. Optionally the velocity carries its own
    Gauss-Markov error ``u`` (same ``tau_s``, ``R sigma_speed_mps`` per axis) scaled to a
    norm of at most ``R kappa_v``, so speeds move by at most ``R kappa_v``.

    Each aircraft broadcasts its accuracy ``accuracy_m = min(2 sigma_t, R kappa_p)`` (the
    95 % bound per axis of its current error law, never above the declared bound), the
    Remote ID quantity filters with ``aircraft_bounds="accuracy"`` read.

    Args:
        R: Intensity in [0, 1] (number or per-row tensor): scales sigma and the bound.
        sigma_m: Stationary position sigma per axis at ``R = 1`` (m, in [0, 1000]; default
            30 = kappa_p / 2).
        tau_s: Correlation time (s, in (0, 1e5]; default 60).
        sigma_speed_mps: Stationary velocity sigma per axis at ``R = 1`` (m/s, in [0, 100];
            default 0: velocity exact).
        zone_gain: Sigma multiplier per unit zone intensity (>= 0, default 1: sigma doubles
            in a full-intensity urban canyon).
        bounds: ``kappa`` (the declared bound is ``R kappa``).
        layout, seed: As for every stage.
    """

    needs_truth = False  # only with zones (their intensity at the true positions)
    broadcast_fields = ("accuracy_m",)

    def __init__(self, R: Any, *, sigma_m: float = 30.0, tau_s: float = 60.0, sigma_speed_mps: float = 0.0,
                 zone_gain: float = 1.0, bounds: GNSSBounds = PAPER_BOUNDS,
                 layout: ObservationLayout | None = None, seed: int | None = None) -> None:
        super().__init__(R, bounds=bounds, layout=layout, seed=seed)
        self.sigma_m = check_physical(sigma_m, "sigma_m", 0.0, 1000.0, "m")
        self.tau_s = check_physical(tau_s, "tau_s", 0.0, 1e5, "s", low_open=True)
        self.sigma_speed_mps = check_physical(sigma_speed_mps, "sigma_speed_mps", 0.0, 100.0, "m/s")
        self.zone_gain = check_physical(zone_gain, "zone_gain", 0.0, 100.0, "")
        self._record(R=self.R, sigma_m=self.sigma_m, tau_s=self.tau_s, sigma_speed_mps=self.sigma_speed_mps,
                     zone_gain=self.zone_gain, bounds=self.bounds)
        self.state: torch.Tensor | None = None  # (B, N, 4): position (2, m), velocity (2, m/s)

    def margins(self) -> Margins:
        speed = self.R_max * self.bounds.kappa_speed_mps if self.sigma_speed_mps > 0 else 0.0
        return Margins(position_m=2.0 * self.R_max * self.bounds.kappa_pos_m, speed_mps=speed)

    def _sigma(self, ctx: StageContext) -> torch.Tensor:
        """``(B, N, 4)`` stationary sigma of each component now."""
        sigma = self._sigma_rows(ctx).expand(ctx.batch, ctx.num_aircraft, 4)
        factor = self._zone_factor(ctx)
        if factor is not None:
            sigma = sigma * factor.unsqueeze(-1)
        return sigma

    def _sigma_rows(self, ctx: StageContext) -> torch.Tensor:
        """``(B or 1, 1, 4)`` ``R sigma`` of each component (before zones)."""
        R = row_value(self.R, ctx, 2)
        unit = ctx.observation.new_tensor([self.sigma_m, self.sigma_m, self.sigma_speed_mps,
                                           self.sigma_speed_mps]).view(1, 1, 4)
        return R * unit

    def _zone_factor(self, ctx: StageContext) -> torch.Tensor | None:
        """``(B, N)`` ``1 + zone_gain I(p)`` at the true positions, ``None`` without zones."""
        zones = self.zone_intensity(ctx) if self.zone_gain > 0 else None
        return None if zones is None else 1.0 + self.zone_gain * zones

    # ------------------------------------------------------------------ in the sensing pass
    def runs_in_pass(self) -> bool:
        return True

    def _pass_allocate(self, rows: int, aircraft: int, dtype: np.dtype) -> PassState:
        state = PassState(rows, aircraft, dtype, shows_velocity=self.sigma_speed_mps > 0)
        state.arrays["state"] = np.zeros((rows, aircraft, 4), dtype)  # the process, advanced in place
        axes = 4 if self.sigma_speed_mps > 0 else 2  # without a velocity sigma its components stay 0
        state.scratch["uniforms"] = np.zeros((2, rows, aircraft, axes))
        state.scratch["prefix"] = np.zeros((rows, aircraft, axes), np.uint64)
        self._pass_views(state)
        return state

    def _pass_views(self, state: PassState) -> None:
        self.state = torch.from_numpy(state.arrays["state"])

    def _pass_kernel(self, ctx: StageContext, state: PassState, restart: np.ndarray, moving: np.ndarray,
                     step: np.ndarray) -> None:
        b, dtype = ctx.batch, ctx.observation.dtype
        uniforms = state.scratch["uniforms"]
        aircraft_kernel.gauss_markov_uniforms(restart, moving, step, ctx.episode_key.numpy(), self.stream_salt,
                                              state.scratch["prefix"], uniforms)
        noise = box_muller_of(*torch.from_numpy(uniforms), dtype).numpy()  # the reference's normals
        sigma = np.ascontiguousarray(self._sigma_rows(ctx).expand(b, 1, 4).reshape(b, 4).numpy())
        factor = self._zone_factor(ctx)
        assert state.truth is not None
        _, speed, heading, active = state.truth
        aircraft_kernel.gauss_markov_rows(
            state.arrays["state"], noise, restart, moving, step, state.last_step,
            *self._pass_decay(state, step, dtype), sigma,
            np.zeros((0, 0), sigma.dtype) if factor is None else factor.numpy(),
            row_array(self.R, self.bounds.kappa_pos_m, b, dtype),
            row_array(self.R, self.bounds.kappa_speed_mps, b, dtype),
            not isinstance(self.R, torch.Tensor), (speed, heading, active), state.errors, state.pending)
        state.show_pending()

    def _allocate(self, ctx: StageContext) -> None:
        self.state = ctx.observation.new_zeros(ctx.batch, ctx.num_aircraft, 4)

    def _restart(self, rows: torch.Tensor, ctx: StageContext) -> None:
        assert self.state is not None
        fresh = self._sigma(ctx) * self.draw_normal(ctx, -1, axes=4)  # counter -1: the initial draw
        self.state = self.masked(rows, fresh, self.state)

    def _advance(self, rows: torch.Tensor, dt_s: torch.Tensor, ctx: StageContext) -> None:
        assert self.state is not None and ctx.step is not None
        # float64 exp/sqrt, rounded: the result must not depend on the batch size (see
        # apply_aircraft_errors)
        phi, gain = self._decay(dt_s)
        phi, gain = phi.view(-1, 1, 1), gain.view(-1, 1, 1)
        noise = self.draw_normal(ctx, ctx.step.view(-1, 1, 1), axes=4)
        new = phi * self.state + self._sigma(ctx) * gain * noise
        self.state = self.masked(rows, new, self.state)

    def _decay(self, dt_s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(phi, sqrt(1 - phi^2))`` of ``(B,)`` steps ``dt_s`` (s), ``phi = exp(-dt / tau_s)``,
        in ``dt_s``'s dtype."""
        phi64 = torch.exp(-dt_s.double() / self.tau_s)
        return phi64.to(dt_s.dtype), torch.sqrt(1.0 - phi64 * phi64).to(dt_s.dtype)

    def _pass_decay(self, state: PassState, step: np.ndarray, dtype: torch.dtype) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_decay` of each row's step since its state (``(B,)`` arrays; elementwise,
        so each row's value is the reference's; the usual one-second step is computed once)."""
        dt = torch.from_numpy(step - state.last_step).to(dtype)
        unit = bool((dt == 1).all())
        if unit and "unit_decay" in state.scratch:
            return state.scratch["unit_decay"][0], state.scratch["unit_decay"][1]
        phi, gain = (x.numpy() for x in self._decay(dt))
        if unit:
            state.scratch["unit_decay"] = np.stack([phi, gain])
        return phi, gain

    def broadcast(self, ctx: StageContext) -> dict[str, torch.Tensor]:
        if self.zone_gain > 0 and ctx.zones is not None:  # sigma follows each aircraft's zone
            return {"accuracy_m": self._accuracy(ctx)}
        # Without zones the accuracy is each row's constant: computed again only when the
        # batch, the dtype, R (a (B,) tensor edited in place included), sigma_m or the bounds
        # change; None (a gradient, or off the CPU): computed every step.
        kept = cached_form(self, "_constant_accuracy", (self.R,), (self.sigma_m, self.bounds, ctx.num_aircraft,
                                                                     ctx.device), ctx.batch,
                           ctx.observation.dtype, lambda: self._accuracy(ctx))
        return {"accuracy_m": self._accuracy(ctx) if kept is None else kept.clone()}

    def _accuracy(self, ctx: StageContext) -> torch.Tensor:
        """``(B, N)`` ``min(2 sigma_t, R kappa_p)`` (m) of every aircraft now."""
        bound = row_value(self.R, ctx) * self.bounds.kappa_pos_m
        sigma = self._sigma(ctx)[..., 0]
        return torch.minimum(2.0 * sigma, bound + 0.0 * sigma)

    def errors(self, ctx: StageContext) -> dict[str, torch.Tensor]:
        assert self.state is not None
        bound = row_value(self.R, ctx, 2) * self.bounds.kappa_pos_m
        out = {"position_error": torch.clamp(self.state[..., :2], -bound, bound)}
        if self.sigma_speed_mps > 0:
            limit = row_value(self.R, ctx, 1) * self.bounds.kappa_speed_mps
            out["velocity_error"] = clip_norm(self.state[..., 2:], limit)
        return out

