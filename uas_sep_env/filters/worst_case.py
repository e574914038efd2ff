"""Worst-case true state over the GNSS uncertainty set (seed paper, "Worst-Case State
Estimation").

Given an observation ``o`` and an assumed bound ``R_max``, the truth lies in
``U(o, R_max) = {s : |s - o|_inf <= R_max kappa}``: each aircraft's position within
``delta_p = R_max kappa_p`` per axis of its observed value, each speed within
``delta_v = R_max kappa_v``, headings exact. For a pair the relative position
``r = p_i - p_j`` therefore ranges over the box ``|r - r~|_inf <= 2 delta_p`` (the Minkowski
difference of the two position boxes; exactly this set, not a relaxation), and the worst
case minimises ``h(r, v_i, v_j) = |r|^2 - D^2 + alpha r.(v_i d_i - v_j d_j)`` over
``r`` in that box and ``v_i, v_j`` in their intervals.

``solver="paper"`` -- the paper's closed form, exactly:
    ``p*_i = p~_i - delta_p sign(r~)``, ``p*_j = p~_j + delta_p sign(r~)`` so
    ``r* = r~ - 2 delta_p sign(r~)`` (``sign(0) = 0``), then
    ``v*_i = v~_i - delta_v sign(r*.d_i)``, ``v*_j = v~_j + delta_v sign(r*.d_j)``.
    It overshoots on an axis where ``|r~| < 2 delta_p`` (it jumps past ``r = 0``).
``solver="exact"`` -- the true minimiser. ``h`` is linear in each speed, so for fixed ``r``
    the minimum is at a corner of the speed box; for each of the four corners
    ``(v_i, v_j) = (v~_i -/+ delta_v, v~_j -/+ delta_v)``, with ``w = v_i d_i - v_j d_j``,
    ``h = sum_axes (r_a^2 + alpha w_a r_a) - D^2`` is separable in the axes and minimised at
    ``r_a = clip(-alpha w_a / 2, r~_a - 2 delta_p, r~_a + 2 delta_p)``; the best corner wins.

**One state per aircraft.** The own speed ``v_i`` is one quantity shared by all of a row's
pairs, so the assembled worst-case state takes it against the **most critical intruder**
``c`` (lowest per-pair worst-case barrier, ties to the nearer slot): ``v*_i`` is pair
``c``'s minimiser. The other pairs keep their positions and intruder speeds, minimised
given that ``v*_i`` (for ``"paper"`` ``r*`` and ``v*_j`` do not depend on ``v_i``; for
``"exact"`` the best of the two ``v_j`` corners with ``v_i = v*_i``). Hence
``min_k h_k(s*) = min_{s in U} min_k h_k(s)`` for ``"exact"``, and pair ``c`` attains it.
Rows with no intruder in view keep the observed own speed. The distance to goal and the
previous action do not enter ``h``; the observed values are already minimisers and are
kept. Invalid slots and inactive rows stay untouched (zeros).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from uas_sep_env.layout import ObservationLayout

from .barrier import barrier, heading_vector
from .degradation import _gather_slot, critical_slot
from .pairs import PairState, read_pairs, write_pairs
from .params import Parameter, per_aircraft, per_slot

__all__ = ["SOLVERS", "PairWorstCase", "WorstCaseState", "pairwise_worst_case",
           "worst_case_state", "worst_case_observation", "filter_margins"]

SOLVERS: tuple[str, ...] = ("paper", "exact")
"""Names accepted by ``solver``."""


@dataclass(frozen=True)
class PairWorstCase:
    """Per-pair minimisers, each pair on its own (own speed free per pair).

    Attributes:
        r: ``(..., N, K, 2)`` worst-case ``p*_i - p*_j`` in m.
        own_speed: ``(..., N, K)`` the pair's ``v*_i`` in m/s.
        speed: ``(..., N, K)`` ``v*_j`` in m/s.
        barrier: ``(..., N, K)`` ``h`` at the pair's minimiser (m^2); ``+inf`` if invalid.
        corner_table: ``"exact"`` only: ``(..., N, K, 2, 2)`` minimum of ``h`` for each speed
            corner ``[own -/+, intruder -/+]``; ``None`` for ``"paper"``.
        r_table: ``"exact"`` only: ``(..., N, K, 2, 2, 2)`` the minimising ``r`` per corner.
        own_corner: ``"exact"`` only: ``(..., N, K)`` long, the pair's own-speed corner
            (0 = minus, 1 = plus).
    """

    r: torch.Tensor
    own_speed: torch.Tensor
    speed: torch.Tensor
    barrier: torch.Tensor
    corner_table: torch.Tensor | None = None
    r_table: torch.Tensor | None = None
    own_corner: torch.Tensor | None = None


@dataclass(frozen=True)
class WorstCaseState:
    """The assembled worst-case state ``s*`` of a batch of rows (module docstring).

    Attributes:
        pairs: The observed pair view (headings, validity, activity).
        r: ``(..., N, K, 2)`` ``r* = p*_i - p*_j`` in m.
        own_speed: ``(..., N)`` ``v*_i`` (against the most critical intruder) in m/s.
        speed: ``(..., N, K)`` ``v*_j`` in m/s.
        barrier: ``(..., N, K)`` ``h_k(s*)`` in m^2, ``+inf`` for invalid slots.
        min_barrier: ``(..., N)`` ``min_k h_k(s*)``, ``+inf`` without an intruder in view.
        critical: ``(..., N)`` long, slot of the most critical intruder (0 if none).
    """

    pairs: PairState
    r: torch.Tensor
    own_speed: torch.Tensor
    speed: torch.Tensor
    barrier: torch.Tensor
    min_barrier: torch.Tensor
    critical: torch.Tensor


def _paper(pairs: PairState, dp: Parameter, dv: Parameter, alpha: Parameter) -> PairWorstCase:
    d_own = heading_vector(pairs.own_heading).unsqueeze(-2)        # (..., N, 1, 2)
    d_int = heading_vector(pairs.heading)                          # (..., N, K, 2)
    r = pairs.r - 2.0 * dp * torch.sign(pairs.r)
    own = pairs.own_speed.unsqueeze(-1) - dv * torch.sign((r * d_own).sum(-1))
    speed = pairs.speed + dv * torch.sign((r * d_int).sum(-1))
    h = barrier(r, own.unsqueeze(-1) * d_own - speed.unsqueeze(-1) * d_int, alpha)
    return PairWorstCase(r, own, speed, h.masked_fill(~pairs.valid, float("inf")))


_CORNER = (-1.0, 1.0)


def _exact(pairs: PairState, dp: Parameter, dv: Parameter, alpha: Parameter) -> PairWorstCase:
    corner = torch.tensor(_CORNER, dtype=pairs.r.dtype, device=pairs.r.device)
    d_own = heading_vector(pairs.own_heading)[..., None, None, None, :]  # (..., N, 1, 1, 1, 2)
    d_int = heading_vector(pairs.heading)[..., None, None, :]           # (..., N, K, 1, 1, 2)
    dv_ = per_slot(dv, 2)
    own = pairs.own_speed[..., None, None, None] + dv_ * corner[:, None]  # (..., N, 1, 2, 1)
    speed = pairs.speed[..., None, None] + dv_ * corner                   # (..., N, K, 1, 2)
    w = own.unsqueeze(-1) * d_own - speed.unsqueeze(-1) * d_int           # (..., N, K, 2, 2, 2)
    centre = pairs.r[..., None, None, :]
    half = per_slot(2.0 * dp, 2)
    r = torch.minimum(torch.maximum(-0.5 * per_slot(alpha, 3) * w, centre - half), centre + half)
    table = barrier(r, w, per_slot(alpha, 2))                              # (..., N, K, 2, 2)
    flat = table.flatten(-2)
    best = flat.argmin(-1)                                                 # (..., N, K)
    h = torch.gather(flat, -1, best.unsqueeze(-1)).squeeze(-1)
    r_best = torch.gather(r.flatten(-3, -2), -2,
                          best[..., None, None].expand(*best.shape, 1, 2)).squeeze(-2)
    own_best = pairs.own_speed.unsqueeze(-1) + dv * corner[best // 2]
    speed_best = pairs.speed + dv * corner[best % 2]
    return PairWorstCase(r_best, own_best, speed_best, h.masked_fill(~pairs.valid, float("inf")),
                         table, r, best // 2)


def _deltas(observation: torch.Tensor, R_max: Parameter, kappa_pos_m: float,
            kappa_speed_mps: float, alpha_s: Parameter) -> tuple[Parameter, Parameter, Parameter]:
    r_max = per_aircraft(R_max, observation, "R_max")
    alpha = per_aircraft(alpha_s, observation, "alpha_s")
    return per_slot(r_max * kappa_pos_m, 2), per_slot(r_max * kappa_speed_mps), per_slot(alpha)


def pairwise_worst_case(layout: ObservationLayout, observation: torch.Tensor, R_max: Parameter,
                        kappa_pos_m: float = 60.0, kappa_speed_mps: float = 2.0,
                        alpha_s: Parameter = 5.0, solver: str = "paper",
                        active: torch.Tensor | None = None) -> PairWorstCase:
    """Minimise ``h`` for every (observer, slot) pair independently (own speed free per pair).

    Args:
        layout: Observation layout.
        observation: ``(..., N, layout.size)`` observed rows ``o``.
        R_max: Assumed degradation bound in [0, 1]; number or tensor of batch shape ``(...)``.
        kappa_pos_m, kappa_speed_mps: ``kappa_p`` (m) and ``kappa_v`` (m/s).
        alpha_s: Barrier weight in s (number or batch tensor).
        solver: ``"paper"`` or ``"exact"``.
        active: Optional ``(..., N)`` mask of flying aircraft.
    """
    return _solve(read_pairs(layout, observation, active), observation, R_max, kappa_pos_m,
                  kappa_speed_mps, alpha_s, solver)


def _solve(pairs: PairState, observation: torch.Tensor, R_max: Parameter, kappa_pos_m: float,
           kappa_speed_mps: float, alpha_s: Parameter, solver: str) -> PairWorstCase:
    dp, dv, alpha = _deltas(observation, R_max, kappa_pos_m, kappa_speed_mps, alpha_s)
    if solver == "paper":
        return _paper(pairs, dp, dv, alpha)
    if solver == "exact":
        return _exact(pairs, dp, dv, alpha)
    raise ValueError(f"unknown solver {solver!r}; choose one of {SOLVERS}")


def worst_case_state(layout: ObservationLayout, observation: torch.Tensor, R_max: Parameter,
                     kappa_pos_m: float = 60.0, kappa_speed_mps: float = 2.0,
                     alpha_s: Parameter = 5.0, solver: str = "paper",
                     active: torch.Tensor | None = None) -> WorstCaseState:
    """The assembled worst-case state ``s* = argmin_{U(o, R_max)} h`` (module docstring).

    Arguments as for :func:`pairwise_worst_case`.
    """
    pairs = read_pairs(layout, observation, active)
    per_pair = _solve(pairs, observation, R_max, kappa_pos_m, kappa_speed_mps, alpha_s, solver)
    critical, seen = critical_slot(per_pair.barrier, pairs.valid)
    own = torch.where(seen, _gather_slot(per_pair.own_speed, critical), pairs.own_speed)
    if per_pair.corner_table is None or per_pair.r_table is None or per_pair.own_corner is None:
        # paper: r*, v*_j independent of v_i
        r, speed = per_pair.r, per_pair.speed
        d_own = heading_vector(pairs.own_heading).unsqueeze(-2)
        v_rel = own[..., None, None] * d_own - speed.unsqueeze(-1) * heading_vector(pairs.heading)
        alpha = per_slot(per_aircraft(alpha_s, observation, "alpha_s"))
        h = barrier(r, v_rel, alpha)
    else:                                                  # exact: best v_j corner given v*_i
        own_corner = _gather_slot(per_pair.own_corner, critical)                  # (..., N)
        k = pairs.valid.shape[-1]
        index = own_corner[..., None, None, None].expand(*own_corner.shape, k, 1, 2)
        table = torch.gather(per_pair.corner_table, -2, index).squeeze(-2)       # (..., N, K, 2)
        best = table.argmin(-1)
        h = torch.gather(table, -1, best.unsqueeze(-1)).squeeze(-1)
        r_index = index[..., None].expand(*index.shape, 2)
        r_own = torch.gather(per_pair.r_table, -3, r_index).squeeze(-3)          # (..., N, K, 2, 2)
        r = torch.gather(r_own, -2, best[..., None, None].expand(*best.shape, 1, 2)).squeeze(-2)
        r_max = per_slot(per_aircraft(R_max, observation, "R_max"))
        corner = torch.where(best == 1, 1.0, -1.0).to(r.dtype)
        speed = pairs.speed + r_max * kappa_speed_mps * corner
    h = h.masked_fill(~pairs.valid, float("inf"))
    return WorstCaseState(pairs=pairs, r=r, own_speed=own, speed=speed, barrier=h,
                          min_barrier=h.min(-1).values, critical=critical)


def worst_case_observation(layout: ObservationLayout, observation: torch.Tensor,
                           R_max: Parameter, kappa_pos_m: float = 60.0,
                           kappa_speed_mps: float = 2.0, alpha_s: Parameter = 5.0,
                           solver: str = "paper",
                           active: torch.Tensor | None = None) -> torch.Tensor:
    """The corrected observation ``o*``: ``o`` with positions and speeds replaced by the
    worst-case state's (seed paper, "GNSS State Observation Filtering"). Arguments as for
    :func:`pairwise_worst_case`; returns ``(..., N, layout.size)``."""
    state = worst_case_state(layout, observation, R_max, kappa_pos_m, kappa_speed_mps,
                             alpha_s, solver, active)
    return write_pairs(layout, observation, state.pairs, state.r, state.own_speed, state.speed)


def filter_margins(R_max: float, kappa_pos_m: float, kappa_speed_mps: float) -> tuple[float, float]:
    """Bound widening ``(position_margin_m, speed_margin_mps)`` that keeps ``o*`` inside the
    declared bounds: the exact solver may move a relative position up to ``2 delta_p``
    outward (the paper's never beyond ``max(|r~|, 2 delta_p)``), speeds by ``delta_v``."""
    return 2.0 * R_max * kappa_pos_m, R_max * kappa_speed_mps
