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

from uas_sep_env.bounds import PAPER_BOUNDS, GNSSBounds
from uas_sep_env.layout import ObservationLayout

from .barrier import barrier_xy
from .pairs import PairList, read_pairs, segment_first_min, segment_min, writable, write_pairs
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


@dataclass(frozen=True)
class WorstCaseState:
    """The assembled worst-case state ``s*`` of a batch of rows (module docstring).

    Flat attributes over the ``Q`` pairs / ``R`` rows of :attr:`pairs`; the properties give
    dense ``(..., N, K)`` / ``(..., N)`` views (zeros, or ``inf`` for barriers, where a slot
    is empty).

    Attributes:
        pairs: The observed pairs (headings, rows, slots).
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


def _paper(pairs: PairList, dp: Parameter, dv: Parameter, alpha: Parameter) -> PairWorstCase:
    (ci, si), (cj, sj) = pairs.own_direction, pairs.direction
    rx = pairs.r_east - 2.0 * dp * torch.sign(pairs.r_east)
    ry = pairs.r_north - 2.0 * dp * torch.sign(pairs.r_north)
    own = pairs.own_speed - dv * torch.sign(rx * ci + ry * si)
    speed = pairs.speed + dv * torch.sign(rx * cj + ry * sj)
    h = barrier_xy(rx, ry, *pairs.relative_velocity(own, speed), alpha)
    return PairWorstCase(pairs, rx, ry, own, speed, h)


def _exact(pairs: PairList, dp: Parameter, dv: Parameter, alpha: Parameter) -> PairWorstCase:
    like = pairs.r_east
    own_sign = like.new_tensor(_OWN_SIGN).unsqueeze(-1)                  # (4, 1)
    intruder_sign = like.new_tensor(_INTRUDER_SIGN).unsqueeze(-1)
    own = pairs.own_speed + dv * own_sign                                  # (4, Q)
    speed = pairs.speed + dv * intruder_sign
    wx, wy = pairs.relative_velocity(own, speed)
    half = 2.0 * dp
    # Separable in the axes: the free minimiser -alpha w / 2, clipped to the r box.
    rx = torch.clamp(-0.5 * alpha * wx, pairs.r_east - half, pairs.r_east + half)
    ry = torch.clamp(-0.5 * alpha * wy, pairs.r_north - half, pairs.r_north + half)
    table = barrier_xy(rx, ry, wx, wy, alpha)                              # (4, Q)
    best = table.argmin(0, keepdim=True)

    def pick(x: torch.Tensor) -> torch.Tensor:
        return torch.gather(x, 0, best).squeeze(0)

    return PairWorstCase(pairs, pick(rx), pick(ry), pick(own), pick(speed), pick(table),
                         table, rx, ry, torch.div(best.squeeze(0), 2, rounding_mode="floor"))


def _solve(pairs: PairList, R_max: Parameter, bounds: GNSSBounds, alpha_s: Parameter,
           solver: str) -> PairWorstCase:
    rate = pairs.pair_parameter(R_max, "R_max")
    alpha = pairs.pair_parameter(alpha_s, "alpha_s")
    dp, dv = rate * bounds.kappa_pos_m, rate * bounds.kappa_speed_mps
    if solver == "paper":
        return _paper(pairs, dp, dv, alpha)
    if solver == "exact":
        return _exact(pairs, dp, dv, alpha)
    raise ValueError(f"unknown solver {solver!r}; choose one of {SOLVERS}")


def pairwise_worst_case(layout: ObservationLayout, observation: torch.Tensor, R_max: Parameter, *,
                        bounds: GNSSBounds = PAPER_BOUNDS, alpha_s: Parameter = 5.0,
                        solver: str = "paper", active: torch.Tensor | None = None,
                        pairs: PairList | None = None) -> PairWorstCase:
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
    """
    pairs = pairs if pairs is not None else read_pairs(layout, observation, active)
    return _solve(pairs, R_max, bounds, alpha_s, solver)


def worst_case_state(layout: ObservationLayout, observation: torch.Tensor, R_max: Parameter, *,
                     bounds: GNSSBounds = PAPER_BOUNDS, alpha_s: Parameter = 5.0,
                     solver: str = "paper", active: torch.Tensor | None = None,
                     pairs: PairList | None = None) -> WorstCaseState:
    """The assembled worst-case state ``s* = argmin_{U(o, R_max)} h`` (module docstring).

    Arguments as for :func:`pairwise_worst_case`.
    """
    pairs = pairs if pairs is not None else read_pairs(layout, observation, active)
    per_pair = _solve(pairs, R_max, bounds, alpha_s, solver)
    critical = segment_first_min(per_pair.barrier, pairs)
    row_speed = pairs.scatter_rows(pairs.row_speed, per_pair.own_speed, critical)
    own = pairs.gather_row(row_speed)
    if (per_pair.corner_barrier is None or per_pair.corner_r_east is None
            or per_pair.corner_r_north is None or per_pair.own_corner is None):
        # paper: r* and v*_j do not depend on v_i; only the barrier changes.
        rx, ry, speed = per_pair.r_east, per_pair.r_north, per_pair.speed
        alpha = pairs.pair_parameter(alpha_s, "alpha_s")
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
        rate = pairs.pair_parameter(R_max, "R_max")
        speed = pairs.speed + rate * bounds.kappa_speed_mps * (2.0 * best.squeeze(0) - 1.0).to(h.dtype)
    return WorstCaseState(pairs=pairs, r_east=rx, r_north=ry, intruder_speed=speed,
                          pair_barrier=h, row_speed=row_speed, critical_pair=critical)


def worst_case_observation(layout: ObservationLayout, observation: torch.Tensor,
                           R_max: Parameter, *, bounds: GNSSBounds = PAPER_BOUNDS,
                           alpha_s: Parameter = 5.0, solver: str = "paper",
                           active: torch.Tensor | None = None,
                           pairs: PairList | None = None, in_place: bool = False) -> torch.Tensor:
    """The corrected observation ``o*``: ``o`` with positions and speeds replaced by the
    worst-case state's (seed paper, "GNSS State Observation Filtering"). Arguments as for
    :func:`pairwise_worst_case` (``in_place``: write into ``observation``, see
    :func:`uas_sep_env.filters.degradation.adversarial_observation`); returns
    ``(..., N, layout.size)``."""
    out = writable(observation, in_place)
    if pairs is None:
        pairs = read_pairs(layout, out, active)  # read from the fresh copy: it is cache-hot
    state = worst_case_state(layout, out, R_max, bounds=bounds, alpha_s=alpha_s, solver=solver,
                             pairs=pairs)
    own = state.pairs.gather_row(state.row_speed)
    return write_pairs(layout, out, state.pairs, state.r_east, state.r_north,
                       state.intruder_speed, own_speed=own, own_from=state.critical_pair, out=out)


def filter_margins(R_max: float, bounds: GNSSBounds = PAPER_BOUNDS) -> tuple[float, float]:
    """Bound widening ``(position_margin_m, speed_margin_mps)`` that keeps ``o*`` inside the
    declared bounds: the exact solver may move a relative position up to ``2 delta_p``
    outward (the paper's never beyond ``max(|r~|, 2 delta_p)``), speeds by ``delta_v``."""
    return 2.0 * R_max * bounds.kappa_pos_m, R_max * bounds.kappa_speed_mps
