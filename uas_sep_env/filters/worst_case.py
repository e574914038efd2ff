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

**Per-aircraft bounds** (issue 11). Each aircraft may have its own bound: ``own_R_max``
``(..., N)`` for the observers and ``intruder_R_max`` ``(..., N, K)`` for the aircraft in each
slot (e.g. from a broadcast accuracy, as Remote ID carries). Then ``delta_p,i = R_i kappa_p``
and the relative box half-width is ``delta_p,i + delta_p,j`` (``2 delta_p`` when equal),
speeds ``delta_v,i = R_i kappa_v``, ``delta_v,j = R_j kappa_v``; both solvers read them.

**Heading uncertainty** ``kappa_psi = bounds.kappa_heading_rad > 0``: headings lie within
``delta_psi = R kappa_psi`` of the observed ones (per aircraft, as the other bounds).

* ``"paper"`` extends the closed form in the paper's spirit: ``r*`` as above, then each
  heading turned by at most ``delta_psi`` toward the worst direction for ``r*`` (``d_i``
  toward ``-r*``, ``d_j`` toward ``r*``), then the speeds by the sign rule at those headings.
  With ``kappa_psi = 0`` it is exactly the paper's form.
* ``"exact"``: for fixed ``r``, ``min h`` over each aircraft's (speed, heading) is closed form
  (the heading closest to ``-r`` / ``r`` within its interval, then the extreme speed by the
  sign of ``r.d``); for fixed speeds and headings, ``r`` is the clipped free minimiser. The
  solver runs this exact block-coordinate descent (``h`` never increases), until no start
  improves (at most 64 sweeps), from the 36 starts {4 speed corners} x {3 own headings: -, 0,
  +} x {3 intruder headings} and keeps the best. With ``kappa_psi = 0`` it is the
  closed-form exact minimiser above, unchanged.

The worst-case state then carries worst-case headings: :attr:`WorstCaseState.pairs` holds
them (so the CBF prediction and the other consumers use them) and
:func:`worst_case_observation` writes them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch

from uas_sep_env.bounds import PAPER_BOUNDS, GNSSBounds
from uas_sep_env.layout import ObservationLayout

from .barrier import barrier_xy
from .fused import paper_worst_case_fused, use_fused
from .pairs import (
    PairList,
    SlotIndex,
    as_rows,
    read_pairs,
    segment_first_min,
    segment_min,
    writable,
    write_pairs,
)
from .params import Parameter

__all__ = ["SOLVERS", "PairWorstCase", "WorstCaseState", "pairwise_worst_case",
           "worst_case_state", "worst_case_observation", "filter_margins"]

SOLVERS: tuple[str, ...] = ("paper", "exact")
"""Names accepted by ``solver``."""

# Speed corners of the exact solver, (own, intruder) signs in this order (argmin takes the
# first of equal corners).
_OWN_SIGN = (-1.0, -1.0, 1.0, 1.0)
_INTRUDER_SIGN = (-1.0, 1.0, -1.0, 1.0)


@dataclass(frozen=True)
class PairWorstCase:
    """Per-pair minimisers, each pair on its own (own speed free per pair), over the ``Q``
    pairs of :attr:`pairs`. Dense ``(..., N, K)`` views: :meth:`PairList.dense`.

    Attributes:
        pairs: The observed pairs.
        r_east, r_north: ``(Q,)`` worst-case ``p*_i - p*_j`` in m.
        own_speed: ``(Q,)`` the pair's ``v*_i`` in m/s.
        speed: ``(Q,)`` ``v*_j`` in m/s.
        barrier: ``(Q,)`` ``h`` at the pair's minimiser (m^2).
        corner_barrier, corner_r_east, corner_r_north: ``"exact"`` only, ``(4, Q)``: the
            minimum of ``h`` and its ``r`` for each speed corner (own, intruder) =
            ``(-,-), (-,+), (+,-), (+,+)``; ``None`` for ``"paper"``.
        own_corner: ``"exact"`` only, ``(Q,)`` long: 0 (minus) or 1 (plus).
        own_heading, heading: ``(Q,)`` worst-case ``psi*_i``, ``psi*_j`` (rad) with heading
            uncertainty; ``None`` when headings are exact.
    """

    pairs: PairList
    r_east: torch.Tensor
    r_north: torch.Tensor
    own_speed: torch.Tensor
    speed: torch.Tensor
    barrier: torch.Tensor
    corner_barrier: torch.Tensor | None = None
    corner_r_east: torch.Tensor | None = None
    corner_r_north: torch.Tensor | None = None
    own_corner: torch.Tensor | None = None
    own_heading: torch.Tensor | None = None
    heading: torch.Tensor | None = None


@dataclass(frozen=True)
class WorstCaseState:
    """The assembled worst-case state ``s*`` of a batch of rows (module docstring).

    Flat attributes over the ``Q`` pairs / ``R`` rows of :attr:`pairs`; the properties give
    dense ``(..., N, K)`` / ``(..., N)`` views (zeros, or ``inf`` for barriers, where a slot
    is empty).

    Attributes:
        pairs: The observed pairs (rows, slots); their headings are the worst-case ones
            (the observed ones when headings are exact).
        r_east, r_north: ``(Q,)`` ``r* = p*_i - p*_j`` in m.
        intruder_speed: ``(Q,)`` ``v*_j`` in m/s.
        pair_barrier: ``(Q,)`` ``h_k(s*)`` in m^2.
        row_speed: ``(R,)`` ``v*_i`` (against the most critical intruder; the observed speed
            in rows without an intruder in view) in m/s.
        critical_pair: ``(Q,)`` bool, the most critical pair of each row.
    """

    pairs: PairList
    r_east: torch.Tensor
    r_north: torch.Tensor
    intruder_speed: torch.Tensor
    pair_barrier: torch.Tensor
    row_speed: torch.Tensor
    critical_pair: torch.Tensor

    @property
    def r(self) -> torch.Tensor:
        """``(..., N, K, 2)`` ``r*`` (zeros in empty slots)."""
        return self.pairs.dense(torch.stack([self.r_east, self.r_north], -1))

    @property
    def speed(self) -> torch.Tensor:
        """``(..., N, K)`` ``v*_j`` (zeros in empty slots)."""
        return self.pairs.dense(self.intruder_speed)

    @property
    def own_speed(self) -> torch.Tensor:
        """``(..., N)`` ``v*_i``."""
        return self.pairs.dense_rows(self.row_speed)

    @property
    def barrier(self) -> torch.Tensor:
        """``(..., N, K)`` ``h_k(s*)``, ``+inf`` in empty slots."""
        return self.pairs.dense(self.pair_barrier, float("inf"))

    @property
    def min_barrier(self) -> torch.Tensor:
        """``(..., N)`` ``min_k h_k(s*)``, ``+inf`` without an intruder in view."""
        return self.pairs.dense_rows(segment_min(self.pair_barrier, self.pairs))

    @property
    def critical(self) -> torch.Tensor:
        """``(..., N)`` long slot of the most critical intruder (0 if none)."""
        p = self.pairs
        slot = torch.zeros(p.num_rows, dtype=torch.long, device=p.row.device)
        return p.dense_rows(p.scatter_rows(slot, p.slot, self.critical_pair))


@dataclass(frozen=True)
class _Bounds:
    """Per-pair half-widths: ``half`` of the ``r`` box (``delta_p,i + delta_p,j``), speeds
    ``dvi``/``dvj``, headings ``dpi``/``dpj`` (``None``: headings exact)."""

    half: Parameter
    dvi: Parameter
    dvj: Parameter
    dpi: Parameter | None = None
    dpj: Parameter | None = None


def _wrap(angle: torch.Tensor) -> torch.Tensor:
    return torch.remainder(angle + math.pi, 2.0 * math.pi) - math.pi


def _turn_toward(heading: torch.Tensor, target: torch.Tensor, limit: Parameter) -> torch.Tensor:
    """The heading within ``limit`` of ``heading`` closest to ``target`` (wrapped)."""
    turn = _wrap(target - heading)
    limit_t = torch.as_tensor(limit, dtype=heading.dtype, device=heading.device)
    return _wrap(heading + torch.maximum(torch.minimum(turn, limit_t), -limit_t))


def _paper(pairs: PairList, b: _Bounds, alpha: Parameter) -> PairWorstCase:
    (ci, si), (cj, sj) = pairs.own_direction, pairs.direction
    rx = pairs.r_east - b.half * torch.sign(pairs.r_east)
    ry = pairs.r_north - b.half * torch.sign(pairs.r_north)
    if b.dpi is None or b.dpj is None:
        own = pairs.own_speed - b.dvi * torch.sign(rx * ci + ry * si)
        speed = pairs.speed + b.dvj * torch.sign(rx * cj + ry * sj)
        h = barrier_xy(rx, ry, *pairs.relative_velocity(own, speed), alpha)
        return PairWorstCase(pairs, rx, ry, own, speed, h)
    # Headings turned toward the worst direction for r* (d_i toward -r*, d_j toward r*).
    theta = torch.atan2(ry, rx)
    moved = (rx != 0) | (ry != 0)
    psi_i = torch.where(moved, _turn_toward(pairs.own_heading, theta + math.pi, b.dpi), pairs.own_heading)
    psi_j = torch.where(moved, _turn_toward(pairs.heading, theta, b.dpj), pairs.heading)
    ci, si, cj, sj = torch.cos(psi_i), torch.sin(psi_i), torch.cos(psi_j), torch.sin(psi_j)
    own = pairs.own_speed - b.dvi * torch.sign(rx * ci + ry * si)
    speed = pairs.speed + b.dvj * torch.sign(rx * cj + ry * sj)
    h = barrier_xy(rx, ry, own * ci - speed * cj, own * si - speed * sj, alpha)
    return PairWorstCase(pairs, rx, ry, own, speed, h, own_heading=psi_i, heading=psi_j)


def _exact(pairs: PairList, b: _Bounds, alpha: Parameter) -> PairWorstCase:
    if b.dpi is not None and b.dpj is not None:
        rx, ry, own, speed, psi_i, psi_j, h = _exact_heading(
            pairs.r_east, pairs.r_north, pairs.own_speed, pairs.own_heading, pairs.speed, pairs.heading,
            b, alpha)
        return PairWorstCase(pairs, rx, ry, own, speed, h, own_heading=psi_i, heading=psi_j)
    like = pairs.r_east
    own_sign = like.new_tensor(_OWN_SIGN).unsqueeze(-1)                  # (4, 1)
    intruder_sign = like.new_tensor(_INTRUDER_SIGN).unsqueeze(-1)
    own = pairs.own_speed + b.dvi * own_sign                               # (4, Q)
    speed = pairs.speed + b.dvj * intruder_sign
    wx, wy = pairs.relative_velocity(own, speed)
    half = b.half
    # Separable in the axes: the free minimiser -alpha w / 2, clipped to the r box.
    rx = torch.clamp(-0.5 * alpha * wx, pairs.r_east - half, pairs.r_east + half)
    ry = torch.clamp(-0.5 * alpha * wy, pairs.r_north - half, pairs.r_north + half)
    table = barrier_xy(rx, ry, wx, wy, alpha)                              # (4, Q)
    best = table.argmin(0, keepdim=True)

    def pick(x: torch.Tensor) -> torch.Tensor:
        return torch.gather(x, 0, best).squeeze(0)

    return PairWorstCase(pairs, pick(rx), pick(ry), pick(own), pick(speed), pick(table),
                         table, rx, ry, torch.div(best.squeeze(0), 2, rounding_mode="floor"))


_HEADING_STARTS = (-1.0, 0.0, 1.0)
_MAX_DESCENT_ITERATIONS = 64
"""Cap on the descent sweeps; the descent stops earlier, once no start's ``h`` decreases."""


def _exact_heading(r_east: torch.Tensor, r_north: torch.Tensor, own_speed: torch.Tensor,
                   own_heading: torch.Tensor, speed: torch.Tensor, heading: torch.Tensor, b: _Bounds,
                   alpha: Parameter) -> tuple[torch.Tensor, ...]:
    """Block-coordinate descent of ``h`` over (r, v_i, psi_i, v_j, psi_j) from 36 starts
    (module docstring); ``(r_east, r_north, v_i, v_j, psi_i, psi_j, h)``, each ``(Q,)``."""
    assert b.dpi is not None and b.dpj is not None
    like = r_east
    starts = [(so, si_, ho, hi) for so, si_ in zip(_OWN_SIGN, _INTRUDER_SIGN, strict=True)
              for ho in _HEADING_STARTS for hi in _HEADING_STARTS]
    col = like.new_tensor(starts).T.unsqueeze(-1)                             # (4, C, 1)
    v_i = own_speed + b.dvi * col[0]                                          # (C, Q)
    v_j = speed + b.dvj * col[1]
    psi_i = _wrap(own_heading + b.dpi * col[2])
    psi_j = _wrap(heading + b.dpj * col[3])
    lo_x, hi_x = r_east - b.half, r_east + b.half
    lo_y, hi_y = r_north - b.half, r_north + b.half

    def best_r(v_i: torch.Tensor, psi_i: torch.Tensor, v_j: torch.Tensor, psi_j: torch.Tensor
               ) -> tuple[torch.Tensor, ...]:
        wx = v_i * torch.cos(psi_i) - v_j * torch.cos(psi_j)
        wy = v_i * torch.sin(psi_i) - v_j * torch.sin(psi_j)
        rx = torch.minimum(torch.maximum(-0.5 * alpha * wx, lo_x), hi_x)
        ry = torch.minimum(torch.maximum(-0.5 * alpha * wy, lo_y), hi_y)
        return rx, ry, wx, wy

    rx, ry, wx, wy = best_r(v_i, psi_i, v_j, psi_j)
    table = barrier_xy(rx, ry, wx, wy, alpha)                                 # (C, Q)
    # Sweep until no start improves (a fixed number of sweeps stopped some starts short of
    # their block-coordinate minimum: hypothesis found one 0.15 above a dense heading grid).
    for _ in range(_MAX_DESCENT_ITERATIONS):
        theta = torch.atan2(ry, rx)
        moved = (rx != 0) | (ry != 0)
        psi_i = torch.where(moved, _turn_toward(own_heading.expand_as(rx), theta + math.pi, b.dpi), psi_i)
        psi_j = torch.where(moved, _turn_toward(heading.expand_as(rx), theta, b.dpj), psi_j)
        v_i = own_speed - b.dvi * torch.sign(rx * torch.cos(psi_i) + ry * torch.sin(psi_i))
        v_j = speed + b.dvj * torch.sign(rx * torch.cos(psi_j) + ry * torch.sin(psi_j))
        rx, ry, wx, wy = best_r(v_i, psi_i, v_j, psi_j)
        swept = barrier_xy(rx, ry, wx, wy, alpha)
        improved = bool((swept < table).any())
        table = swept
        if not improved:
            break
    best = table.argmin(0, keepdim=True)

    def pick(x: torch.Tensor) -> torch.Tensor:
        return torch.gather(x.expand_as(table), 0, best).squeeze(0)

    return pick(rx), pick(ry), pick(v_i), pick(v_j), pick(psi_i), pick(psi_j), pick(table)


def _pair_values(pairs: PairList, values: torch.Tensor | None, name: str) -> torch.Tensor | None:
    """``(..., N, K)`` (per slot) or ``(..., N)`` (per row) values as ``(Q,)``."""
    if values is None:
        return None
    values = torch.as_tensor(values).to(device=pairs.r_east.device, dtype=pairs.r_east.dtype)
    rows_shape = tuple(pairs.shape[:-1])
    if tuple(values.shape) == rows_shape:
        return values.reshape(-1).index_select(0, pairs.row)
    if tuple(values.shape) == (*rows_shape, pairs.num_slots):
        return values.reshape(-1).index_select(0, pairs.row * pairs.num_slots + pairs.slot)
    raise ValueError(f"{name} must have shape {rows_shape} (per aircraft row) or "
                     f"{(*rows_shape, pairs.num_slots)} (per intruder slot), got {tuple(values.shape)}")


def _check_rates(values: torch.Tensor | None, name: str) -> None:
    if values is not None and not bool(((values >= 0) & (values <= 1)).all()):
        raise ValueError(f"{name} must be in [0, 1]")


def _pair_bounds(pairs: PairList, R_max: Parameter, bounds: GNSSBounds,
                 own_R_max: torch.Tensor | None, intruder_R_max: torch.Tensor | None) -> _Bounds:
    rate = pairs.pair_parameter(R_max, "R_max")
    own = _pair_values(pairs, own_R_max, "own_R_max")
    intruder = _pair_values(pairs, intruder_R_max, "intruder_R_max")
    _check_rates(own, "own_R_max")
    _check_rates(intruder, "intruder_R_max")
    heading = bounds.kappa_heading_rad > 0
    if own is None and intruder is None:
        dp, dv = rate * bounds.kappa_pos_m, rate * bounds.kappa_speed_mps
        dpsi = rate * bounds.kappa_heading_rad if heading else None
        return _Bounds(2.0 * dp, dv, dv, dpsi, dpsi)
    ri = own if own is not None else rate
    rj = intruder if intruder is not None else rate
    return _Bounds((ri + rj) * bounds.kappa_pos_m, ri * bounds.kappa_speed_mps, rj * bounds.kappa_speed_mps,
                   ri * bounds.kappa_heading_rad if heading else None,
                   rj * bounds.kappa_heading_rad if heading else None)


def _solve(pairs: PairList, R_max: Parameter, bounds: GNSSBounds, alpha_s: Parameter,
           solver: str, own_R_max: torch.Tensor | None = None,
           intruder_R_max: torch.Tensor | None = None) -> PairWorstCase:
    alpha = pairs.pair_parameter(alpha_s, "alpha_s")
    b = _pair_bounds(pairs, R_max, bounds, own_R_max, intruder_R_max)
    if solver == "paper":
        return _paper(pairs, b, alpha)
    if solver == "exact":
        return _exact(pairs, b, alpha)
    raise ValueError(f"unknown solver {solver!r}; choose one of {SOLVERS}")


def pairwise_worst_case(layout: ObservationLayout, observation: torch.Tensor, R_max: Parameter, *,
                        bounds: GNSSBounds = PAPER_BOUNDS, alpha_s: Parameter = 5.0,
                        solver: str = "paper", active: torch.Tensor | None = None,
                        pairs: PairList | None = None, own_R_max: torch.Tensor | None = None,
                        intruder_R_max: torch.Tensor | None = None) -> PairWorstCase:
    """Minimise ``h`` for every (observer, slot) pair independently (own speed free per pair).

    Args:
        layout: Observation layout.
        observation: ``(..., N, layout.size)`` observed rows ``o``.
        R_max: Assumed degradation bound in [0, 1]; number or tensor of batch shape ``(...)``.
        bounds: ``kappa`` (``kappa_p`` in m, ``kappa_v`` in m/s).
        alpha_s: Barrier weight in s (number or batch tensor).
        solver: ``"paper"`` or ``"exact"``.
        active: Optional ``(..., N)`` mask of flying aircraft.
        pairs: The pair list of ``observation``, if already read.
        own_R_max: Optional ``(..., N)`` per-aircraft bound of each observer (in [0, 1];
            replaces ``R_max`` for the own quantities).
        intruder_R_max: Optional ``(..., N, K)`` bound of the aircraft in each slot (or
            ``(..., N)`` per row), replacing ``R_max`` for the intruder's quantities.
    """
    pairs = pairs if pairs is not None else read_pairs(layout, observation, active)
    return _solve(pairs, R_max, bounds, alpha_s, solver, own_R_max, intruder_R_max)


def worst_case_state(layout: ObservationLayout, observation: torch.Tensor, R_max: Parameter, *,
                     bounds: GNSSBounds = PAPER_BOUNDS, alpha_s: Parameter = 5.0,
                     solver: str = "paper", active: torch.Tensor | None = None,
                     pairs: PairList | None = None, own_R_max: torch.Tensor | None = None,
                     intruder_R_max: torch.Tensor | None = None) -> WorstCaseState:
    """The assembled worst-case state ``s* = argmin_{U(o, R_max)} h`` (module docstring).

    Arguments as for :func:`pairwise_worst_case`.
    """
    pairs = pairs if pairs is not None else read_pairs(layout, observation, active)
    per_pair = _solve(pairs, R_max, bounds, alpha_s, solver, own_R_max, intruder_R_max)
    critical = segment_first_min(per_pair.barrier, pairs)
    row_speed = pairs.scatter_rows(pairs.row_speed, per_pair.own_speed, critical)
    own = pairs.gather_row(row_speed)
    alpha = pairs.pair_parameter(alpha_s, "alpha_s")
    if per_pair.own_heading is not None and per_pair.heading is not None:
        # Heading uncertainty: the own heading (like the own speed) from the critical pair.
        row_heading = pairs.scatter_rows(pairs.row_heading, per_pair.own_heading, critical)
        own_heading = pairs.gather_row(row_heading)
        if solver == "exact":
            # The other pairs re-minimised with the own (speed, heading) fixed.
            b = _pair_bounds(pairs, R_max, bounds, own_R_max, intruder_R_max)
            assert b.dpj is not None
            fixed = _Bounds(b.half, 0.0, b.dvj, 0.0, b.dpj)
            rx, ry, _, speed, _, heading, h = _exact_heading(
                pairs.r_east, pairs.r_north, own, own_heading, pairs.speed, pairs.heading, fixed, alpha)
        else:
            rx, ry, speed, heading = per_pair.r_east, per_pair.r_north, per_pair.speed, per_pair.heading
        worst_pairs = replace(pairs, heading=heading, own_heading=own_heading, row_heading=row_heading)
        if solver != "exact":
            h = barrier_xy(rx, ry, *worst_pairs.relative_velocity(own, speed), alpha)
        return WorstCaseState(pairs=worst_pairs, r_east=rx, r_north=ry, intruder_speed=speed,
                              pair_barrier=h, row_speed=row_speed, critical_pair=critical)
    if (per_pair.corner_barrier is None or per_pair.corner_r_east is None
            or per_pair.corner_r_north is None or per_pair.own_corner is None):
        # paper: r* and v*_j do not depend on v_i; only the barrier changes.
        rx, ry, speed = per_pair.r_east, per_pair.r_north, per_pair.speed
        h = barrier_xy(rx, ry, *pairs.relative_velocity(own, speed), alpha)
    else:
        # exact: the best intruder corner given the critical pair's own corner.
        zero = torch.zeros(pairs.num_rows, dtype=torch.long, device=own.device)
        own_corner = pairs.gather_row(pairs.scatter_rows(zero, per_pair.own_corner, critical))
        index = torch.stack([2 * own_corner, 2 * own_corner + 1])          # (2, Q)
        table = torch.gather(per_pair.corner_barrier, 0, index)
        best = table.argmin(0, keepdim=True)

        def pick(x: torch.Tensor) -> torch.Tensor:
            return torch.gather(torch.gather(x, 0, index), 0, best).squeeze(0)

        h = pick(per_pair.corner_barrier)
        rx, ry = pick(per_pair.corner_r_east), pick(per_pair.corner_r_north)
        dvj = _pair_bounds(pairs, R_max, bounds, own_R_max, intruder_R_max).dvj
        speed = pairs.speed + dvj * (2.0 * best.squeeze(0) - 1.0).to(h.dtype)
    return WorstCaseState(pairs=pairs, r_east=rx, r_north=ry, intruder_speed=speed,
                          pair_barrier=h, row_speed=row_speed, critical_pair=critical)


def worst_case_observation(layout: ObservationLayout, observation: torch.Tensor,
                           R_max: Parameter, *, bounds: GNSSBounds = PAPER_BOUNDS,
                           alpha_s: Parameter = 5.0, solver: str = "paper",
                           active: torch.Tensor | None = None,
                           pairs: PairList | None = None, in_place: bool = False,
                           own_R_max: torch.Tensor | None = None,
                           intruder_R_max: torch.Tensor | None = None,
                           index: SlotIndex | None = None, kernel: str = "auto") -> torch.Tensor:
    """The corrected observation ``o*``: ``o`` with positions and speeds replaced by the
    worst-case state's (seed paper, "GNSS State Observation Filtering"). Arguments as for
    :func:`pairwise_worst_case` (``in_place``: write into ``observation``, see
    :func:`uas_sep_env.filters.degradation.adversarial_observation`; ``index`` and
    ``kernel`` as there: the fused kernel covers ``solver="paper"`` with exact headings and
    no per-aircraft bounds); returns ``(..., N, layout.size)``."""
    fast = use_fused(kernel, as_rows(observation, layout),
                     fused_covers(solver, bounds, own_R_max, intruder_R_max), (R_max, alpha_s))
    out = writable(observation, in_place)
    if fast:
        paper_worst_case_fused(layout, out, R_max, bounds.kappa_pos_m, bounds.kappa_speed_mps, alpha_s,
                               pairs, index, write=True)
        return out
    if pairs is None:
        pairs = read_pairs(layout, out, active, index)  # read from the fresh copy: it is cache-hot
    state = worst_case_state(layout, out, R_max, bounds=bounds, alpha_s=alpha_s, solver=solver,
                             pairs=pairs, own_R_max=own_R_max, intruder_R_max=intruder_R_max)
    own = state.pairs.gather_row(state.row_speed)
    headings = {}
    if state.pairs is not pairs:  # worst-case headings (heading uncertainty)
        headings = {"heading": state.pairs.heading, "own_heading": state.pairs.own_heading}
    return write_pairs(layout, out, state.pairs, state.r_east, state.r_north,
                       state.intruder_speed, own_speed=own, own_from=state.critical_pair, out=out,
                       **headings)


def fused_covers(solver: str, bounds: GNSSBounds, own_R_max: torch.Tensor | None,
                 intruder_R_max: torch.Tensor | None) -> bool:
    """Whether the fused kernel implements these options (``solver="paper"``, exact
    headings, one bound per batch row); unknown solvers go to the torch path, which rejects
    them."""
    return (solver == "paper" and bounds.kappa_heading_rad == 0 and own_R_max is None
            and intruder_R_max is None)


def filter_margins(R_max: float, bounds: GNSSBounds = PAPER_BOUNDS) -> tuple[float, float]:
    """Bound widening ``(position_margin_m, speed_margin_mps)`` that keeps ``o*`` inside the
    declared bounds: the exact solver may move a relative position up to ``2 delta_p``
    outward (the paper's never beyond ``max(|r~|, 2 delta_p)``), speeds by ``delta_v``."""
    return 2.0 * R_max * bounds.kappa_pos_m, R_max * bounds.kappa_speed_mps
