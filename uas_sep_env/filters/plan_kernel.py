"""Backup-plan closest approach in closed form per segment, compiled (numba): the kernel of the
predictive filter (:mod:`uas_sep_env.filters.predictive`) and of the certified filter
(:mod:`uas_sep_env.filters.certified`).

A **plan** ``(a, b)`` applies code ``a`` for the first step, then holds code ``b``; the own
speed follows the environment's law every step, ``v(k) = clip(v(k-1) + 2.57 c_k, 7.5, 36)``.
While ``b`` still changes the speed (at most ``(36 - 7.5) / 2.57 < 12`` steps) the plan is
walked step by step; from the step where the speed stops changing (at once for ``b = hold``)
the relative motion ``p(k) = p(k0) + (k - k0) V`` is linear and its closest approach has a
closed form: over whole steps, the two integers around the vertex of a quadratic
(:func:`stretch_min_sq`); over continuous time with an error radius that grows linearly, the
minimum of the convex ``|P + s V| - e s`` (:func:`lower_bound_on_stretch`). So a plan costs
a few steps plus one closed form, not ``H`` steps.

Each formula is one scalar function, inlined into the array loops; the loops take their
inputs as named records (:class:`SpeedLaw`, :class:`PlanPairs`, :class:`PlanErrors`), never
positional coefficient arrays. Arithmetic is in float64 whatever the rows' dtype.

A leaf module (numba only): numba's on-disk cache does not notice when a jitted function
called from another file changes, so the helpers and their callers live together here.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

try:  # numba is a dependency; without it the torch functions serve (predictive) or nothing does
    import numba
except ImportError:  # pragma: no cover - exercised only where numba is absent
    numba = None

AVAILABLE = numba is not None

__all__ = ["AVAILABLE", "SpeedLaw", "PlanPairs", "PlanErrors", "NUM_PLANS", "speed_after", "stretch_min_sq",
           "plan_min_sq", "code_closest_sq", "predictive_rows", "segment_lower_bound",
           "lower_bound_on_stretch", "lower_bound_on_step", "diverging_bound", "plan_lower_bound", "certified_rows"]

NUM_PLANS = 9
"""Plans ``(a, b)`` numbered ``3 a + b`` (codes 0, 1, 2: decelerate, hold, accelerate)."""


class SpeedLaw(NamedTuple):
    """The own speed law and the plans' time grid.

    Attributes:
        step_mps: Speed change of one accelerate / decelerate step (m/s).
        low_mps, high_mps: The speed envelope (m/s).
        dt_s: Step length (s).
        steps: Horizon ``H`` in steps.
    """

    step_mps: float
    low_mps: float
    high_mps: float
    dt_s: float
    steps: int


class PlanPairs(NamedTuple):
    """The ``Q`` pairs a plan kernel walks, sorted by row (float64 / int64 / bool arrays, ``(Q,)``).

    Attributes:
        row: Flat observer row of each pair.
        r_east, r_north: ``r = p_i - p_j`` at the decision time (m).
        own_speed: ``v_i`` (m/s), before the first code is applied.
        speed: ``v_j`` (m/s), constant over the horizon.
        ci, si, cj, sj: Cosine and sine of ``psi_i`` and ``psi_j``.
        constrain: Whether the pair counts (e.g. right of way); others give ``+inf``.
    """

    row: np.ndarray
    r_east: np.ndarray
    r_north: np.ndarray
    own_speed: np.ndarray
    speed: np.ndarray
    ci: np.ndarray
    si: np.ndarray
    cj: np.ndarray
    sj: np.ndarray
    constrain: np.ndarray


class PlanErrors(NamedTuple):
    """Per pair ``(Q,)`` error radii of the certified filter (m, m/s; float64).

    Attributes:
        position_m: Bound on ``|r_true - r_observed|`` at the decision time (Euclidean).
        speed_mps: Growth rate of the bound on the displacement error from both speed errors,
            ``|dS_i d_i - dS_j d_j| <= speed_mps t``.
    """

    position_m: np.ndarray
    speed_mps: np.ndarray


# ----------------------------------------------------------------------------- scalar formulas
def speed_after(v, change, law):  # pragma: no cover - compiled by numba
    """``clip(v + change * step, low, high)``: the environment's speed law for one step."""
    x = v + change * law.step_mps
    x = law.low_mps if x < law.low_mps else x
    return law.high_mps if x > law.high_mps else x


def stretch_min_sq(px, py, vx, vy, m_max):  # pragma: no cover - compiled by numba
    """``min |P + m V|^2`` over the integers ``m = 1..m_max`` (``m_max >= 1``): the convex
    quadratic's minimum over integers is at the floor or the ceiling of its vertex
    ``-P.V / |V|^2``, clipped to the range."""
    vv = vx * vx + vy * vy
    m = 1.0
    if vv > 0.0:
        m = math.floor(-(px * vx + py * vy) / vv)
        m = 1.0 if m < 1.0 else (m_max if m > m_max else m)
    ax = px + m * vx
    ay = py + m * vy
    best = ax * ax + ay * ay
    if m + 1.0 <= m_max:
        bx = ax + vx
        by = ay + vy
        other = bx * bx + by * by
        best = other if other < best else best
    return best


def plan_min_sq(rx, ry, ux, uy, ci, si, v, change, law, floor_sq):  # pragma: no cover - numba
    """Least ``|r(k)|^2`` over the steps ``k = 1..H`` of a plan whose speed is ``v`` over the
    first step and then changes by ``change`` (-1, 0, +1) each step; the intruder moves by
    ``(ux, uy)`` m/s. Returns early, with a value ``<= floor_sq``, once the plan cannot beat
    ``floor_sq`` (the best backup so far)."""
    dt = law.dt_s
    px = rx + dt * (v * ci - ux)
    py = ry + dt * (v * si - uy)
    best = px * px + py * py
    if best <= floor_sq:
        return best
    k = 1
    while k < law.steps:
        nv = speed_after(v, change, law)
        if nv == v:
            break
        v = nv
        px += dt * (v * ci - ux)
        py += dt * (v * si - uy)
        k += 1
        d = px * px + py * py
        best = d if d < best else best
        if best <= floor_sq:
            return best
    if k < law.steps:  # constant speed from step k on: a linear stretch
        tail = stretch_min_sq(px, py, dt * (v * ci - ux), dt * (v * si - uy), float(law.steps - k))
        best = tail if tail < best else best
    return best


def code_closest_sq(rx, ry, ux, uy, ci, si, v0, code, law, best_backup):  # pragma: no cover - numba
    """Squared closest approach of first code ``code`` (0, 1, 2): ``max_b min_k |r_ab(k)|^2``
    over the backups (``best_backup``), or the code held (``b = a``)."""
    change = code - 1.0
    v1 = speed_after(v0, change, law)
    # After the first step every plan moves p(1) by sums of steps (v d_i - u) dt with v in
    # the envelope: a triangle with apex p(1) and edges along (low d_i - u), (high d_i - u).
    # When p(1) makes a non-negative product with both edges the apex is the triangle's
    # point nearest the origin, so every backup's least sample is the first one.
    px = rx + law.dt_s * (v1 * ci - ux)
    py = ry + law.dt_s * (v1 * si - uy)
    if law.steps == 1 or (px * (law.low_mps * ci - ux) + py * (law.low_mps * si - uy) >= 0.0
                          and px * (law.high_mps * ci - ux) + py * (law.high_mps * si - uy) >= 0.0):
        return px * px + py * py
    if not best_backup:
        return plan_min_sq(rx, ry, ux, uy, ci, si, v1, change, law, -1.0)
    best = plan_min_sq(rx, ry, ux, uy, ci, si, v1, 0.0, law, -1.0)
    # The backup that moves the own aircraft away along its track first (r.d_i > 0: the
    # intruder is behind), so the other one is abandoned as soon as it falls below it.
    first = 1.0 if px * ci + py * si > 0.0 else -1.0
    for backup in (first, -first):
        value = plan_min_sq(rx, ry, ux, uy, ci, si, v1, backup, law, best)
        best = value if value > best else best
    return best


def lower_rows(worst, r, c, value):  # pragma: no cover - compiled by numba
    """``worst[r, c] = min(worst[r, c], value)`` with NaN kept, as torch's ``amin``."""
    current = worst[r, c]
    if current == current and not value >= current:
        worst[r, c] = value


def segment_lower_bound(px, py, vx, vy, duration, e0, ev):  # pragma: no cover - compiled by numba
    """``min_{0 <= s <= duration} |P + s V| - (e0 + ev s)``: a convex function of ``s``.

    With ``|V| <= ev`` it never increases (its slope is at most ``|V| - ev``): the end. Else
    its stationary point has ``P + s V`` at along-track coordinate
    ``x = ev h / sqrt(|V|^2 - ev^2)`` (``h``: the distance of the line from the origin),
    clipped to the segment."""
    vv = vx * vx + vy * vy
    s = duration
    if vv > ev * ev:
        # s* = (x - along) / |V| with along = P.V / |V|, x = ev h / sqrt(|V|^2 - ev^2) and
        # h^2 = |P|^2 - along^2, rearranged to take fewer square roots and divisions.
        pv = px * vx + py * vy
        inv = 1.0 / vv
        s = -pv * inv
        if ev > 0.0:
            perp_sq = px * px + py * py - pv * pv * inv
            if perp_sq > 0.0:
                s += ev * math.sqrt(perp_sq / (vv * (vv - ev * ev)))
        s = 0.0 if s < 0.0 else (duration if s > duration else s)
    qx = px + s * vx
    qy = py + s * vy
    return math.sqrt(qx * qx + qy * qy) - (e0 + ev * s)


def lower_bound_on_stretch(px, py, vx, vy, t0, duration, e0, ev):  # pragma: no cover - numba
    """:func:`segment_lower_bound` of a stretch that starts at time ``t0`` (its error radius
    ``e0 + ev t0`` there)."""
    return segment_lower_bound(px, py, vx, vy, duration, e0 + ev * t0, ev)


def lower_bound_on_step(px, py, vx, vy, t0, duration, e0, ev):  # pragma: no cover - numba
    """A cheaper bound for one step: the least ``|P + s V|`` over the step minus the error
    radius at its end, ``e0 + ev (t0 + duration)`` (at most ``ev duration`` below
    :func:`lower_bound_on_stretch`; equal to it when ``ev = 0``)."""
    vv = vx * vx + vy * vy
    s = 0.0
    if vv > 0.0:
        s = -(px * vx + py * vy) / vv
        s = 0.0 if s < 0.0 else (duration if s > duration else s)
    qx = px + s * vx
    qy = py + s * vy
    return math.sqrt(qx * qx + qy * qy) - (e0 + ev * (t0 + duration))


def diverging_bound(rx, ry, ux, uy, ci, si, law, e0, ev):  # pragma: no cover - compiled by numba
    """``|r| - e0`` when it is every plan's bound, else ``-inf``. Every plan's relative velocity
    is ``v d_i - u`` with ``v`` in the envelope; when both extremes move away from the
    origin along ``n = r / |r|`` at ``ev`` or faster, ``|r(t)| >= n . r(t) >= |r| + ev t``,
    so the bound's minimum is at ``t = 0``."""
    norm = math.sqrt(rx * rx + ry * ry)
    if norm == 0.0:
        return -math.inf
    slow = (rx * (law.low_mps * ci - ux) + ry * (law.low_mps * si - uy)) / norm
    fast = (rx * (law.high_mps * ci - ux) + ry * (law.high_mps * si - uy)) / norm
    if slow >= ev and fast >= ev:
        return norm - e0
    return -math.inf


def plan_lower_bound(rx, ry, ux, uy, ci, si, v, change, law, e0, ev, floor):  # pragma: no cover - numba
    """Lower bound on the true separation (m) along a plan over the continuous time
    ``[0, H dt]``: the nominal relative track (piecewise linear: the own speed is constant
    within each step) minus the error radius ``e0 + ev t``, minimised in closed form on the
    final constant-speed stretch (:func:`lower_bound_on_stretch`) and, on each step while
    the speed still changes, the track's least distance minus the radius at the step's end
    (:func:`lower_bound_on_step`: at most ``ev dt`` looser). Returns early, with a value
    ``<= floor``, once the plan cannot beat ``floor``."""
    dt = law.dt_s
    px, py = rx, ry
    k = 0
    best = math.inf
    while k < law.steps:
        vx = v * ci - ux
        vy = v * si - uy
        nv = speed_after(v, change, law)
        if nv == v or k == law.steps - 1:  # constant from here: one linear stretch to H
            value = lower_bound_on_stretch(px, py, vx, vy, k * dt, (law.steps - k) * dt, e0, ev)
            return value if value < best else best
        value = lower_bound_on_step(px, py, vx, vy, k * dt, dt, e0, ev)
        best = value if value < best else best
        if best <= floor:
            return best
        px += dt * vx
        py += dt * vy
        v = nv
        k += 1
    return best


# ----------------------------------------------------------------------------- array loops
def predictive_rows(pairs, law, best_backup, separation, worst):  # pragma: no cover - numba
    """Each row's slack per first code, ``min_k sqrt(closest_sq) - separation``, lowered into
    ``worst (R, 3)`` (filled with ``+inf`` by the caller)."""
    for p in range(pairs.row.shape[0]):
        if not pairs.constrain[p]:
            continue
        r = pairs.row[p]
        ux = pairs.speed[p] * pairs.cj[p]
        uy = pairs.speed[p] * pairs.sj[p]
        for code in range(3):
            sq = code_closest_sq(pairs.r_east[p], pairs.r_north[p], ux, uy, pairs.ci[p], pairs.si[p],
                                 pairs.own_speed[p], float(code), law, best_backup)
            lower_rows(worst, r, code, math.sqrt(sq if sq > 0.0 else 0.0) - separation)


def certified_rows(pairs, errors, law, separation, plans, slack, backup):  # pragma: no cover - numba
    """Each row's certified slack per first code: ``max_b min_k LB_ab,k - separation`` (one
    plan ``(a, b)`` for all the row's pairs), into ``slack (R, 3)`` (``+inf`` by the caller)
    and the maximising backup code into ``backup (R, 3)`` (ties: hold, then decelerate);
    ``plans (9,)``: work array, the current row's least bound per plan (a plan abandoned by
    :func:`plan_lower_bound` holds a value below the chosen one)."""
    q = pairs.row.shape[0]
    for p in range(q):
        r = pairs.row[p]
        first = p == 0 or pairs.row[p - 1] != r
        last = p + 1 == q or pairs.row[p + 1] != r
        if first:
            plans[:] = math.inf
        if pairs.constrain[p]:
            certify_pair(pairs, errors, law, p, first and last, plans)
        if not last:
            continue
        for code in range(3):
            best, arg = plans[3 * code + 1], 1
            for b in (0, 2):
                value = plans[3 * code + b]
                if value > best:
                    best, arg = value, b
            slack[r, code] = best - separation
            backup[r, code] = arg


def certify_pair(pairs, errors, law, p, alone, plans):  # pragma: no cover - compiled by numba
    """Lower the row's least bound per plan, ``plans (9,)``, by pair ``p``'s. For a row's only
    pair (``alone``) a backup that falls below the best one of its code so far is abandoned."""
    ux = pairs.speed[p] * pairs.cj[p]
    uy = pairs.speed[p] * pairs.sj[p]
    e0, ev = errors.position_m[p], errors.speed_mps[p]
    shortcut = diverging_bound(pairs.r_east[p], pairs.r_north[p], ux, uy, pairs.ci[p], pairs.si[p], law, e0, ev)
    if shortcut > -math.inf:
        for plan in range(9):
            lower_rows_1d(plans, plan, shortcut)
        return
    for code in range(3):
        v1 = speed_after(pairs.own_speed[p], code - 1.0, law)
        best = -math.inf
        for b in (1, 0, 2):
            value = plan_lower_bound(pairs.r_east[p], pairs.r_north[p], ux, uy, pairs.ci[p], pairs.si[p], v1,
                                     b - 1.0, law, e0, ev, best if alone else -math.inf)
            lower_rows_1d(plans, 3 * code + b, value)
            best = value if value > best else best


def lower_rows_1d(values, c, value):  # pragma: no cover - compiled by numba
    """``values[c] = min(values[c], value)`` with NaN kept, as torch's ``amin``."""
    current = values[c]
    if current == current and not value >= current:
        values[c] = value


if AVAILABLE:
    _jit = numba.njit(cache=True, nogil=True)
    _inline = numba.njit(cache=True, nogil=True, inline="always")
    speed_after, stretch_min_sq, plan_min_sq = _inline(speed_after), _inline(stretch_min_sq), _inline(plan_min_sq)
    code_closest_sq, lower_rows = _inline(code_closest_sq), _inline(lower_rows)
    segment_lower_bound, lower_bound_on_stretch = _inline(segment_lower_bound), _inline(lower_bound_on_stretch)
    lower_bound_on_step, diverging_bound = _inline(lower_bound_on_step), _inline(diverging_bound)
    plan_lower_bound, certify_pair, lower_rows_1d = _inline(plan_lower_bound), _inline(certify_pair), \
        _inline(lower_rows_1d)
    predictive_rows, certified_rows = _jit(predictive_rows), _jit(certified_rows)
