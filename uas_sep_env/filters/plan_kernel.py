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

The predictive filter's plans are walked **in lanes** (:func:`predictive_rows`): one lane per
(pair, first code) of a block of pairs, all lanes of a block stepping together through one
backup at a time in branch-free loops that LLVM vectorises; each lane does the very float
operations, in the same order, that a plan walked on its own does, so the results are those
of the scalar walk bit for bit (``tests/filters/test_plan_kernel_regression.py``). With the
best backup, a **screen** comes first (:func:`screen_lanes`): a lane's value lies between its
hold backup's walk (a closed form) and its first sample, so lanes where the two meet are
settled without a walk, and lanes whose hold walk exceeds their row's least first sample
cannot be the row's minimum; only the rest are walked (~30 % of the lanes of dense traffic).

Each formula is one scalar function, inlined into the array loops; the loops take their
inputs as named records (:class:`SpeedLaw`, :class:`PlanPairs`, :class:`PlanErrors`), never
positional coefficient arrays. Arithmetic is in float64 whatever the rows' dtype.

A leaf module (numba only): numba's on-disk cache does not notice when a jitted function
called from another file changes, so the helpers and their callers live together here; the
one caller elsewhere is the sensing pass (:mod:`uas_sep_env.simulator.sensing_kernel` runs
:func:`predictive_rows` for the predictive filter's sensing form), whose cached pass must be
recompiled with it (its ``__pycache__`` entries removed) when this file changes.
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

__all__ = ["AVAILABLE", "SpeedLaw", "PlanPairs", "PlanErrors", "PlanLanes", "LANE_BLOCK", "NUM_PLANS",
           "speed_after", "first_sample", "first_is_closest",
           "stretch_min_sq", "new_lanes", "speed_order", "fill_lanes", "walk_lanes", "closest_lanes",
           "predictive_rows", "ScreenedLanes", "screen_lanes", "walk_screened",
           "segment_lower_bound", "lower_bound_on_stretch", "lower_bound_on_step", "diverging_bound",
           "certified_lanes", "bound_lanes", "certified_rows", "error_radii"]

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


LANE_BLOCK = 128
"""Pairs per block of :func:`predictive_rows` and :func:`certified_rows`: the ``3 x 128``
lanes' work arrays stay in L1 (blocks of 32 and 256 measured slower)."""


class PlanLanes(NamedTuple):
    """Work arrays of the plan kernels (:func:`predictive_rows`, :func:`certified_rows`): one
    lane per (pair, first code) of a block of :data:`LANE_BLOCK` pairs, lane ``a count + i``
    for first code ``a`` of the block's pair ``i`` (float64 ``(3 LANE_BLOCK,)``; ``plan``
    ``(3, 3 LANE_BLOCK)``).

    Attributes:
        ci, si: Own heading's cosine and sine.
        ux, uy: The intruder's velocity (m/s).
        v1: The first code's speed (m/s).
        fx, fy: The first sample ``p(1)`` (m).
        change: The speed change per step of the plan being walked (m/s).
        v, px, py, best, k: A walk's speed, position, least ``|p|^2`` and step.
        plan: Each walk's result (backups decelerate, hold, accelerate): the least ``|p|^2``
            (predictive) or the separation bound (m, certified).
        slack: Each lane's slack (m).
        e0, ev: The certified filter's error radius at ``t = 0`` (m) and its growth (m/s).
    """

    ci: np.ndarray
    si: np.ndarray
    ux: np.ndarray
    uy: np.ndarray
    v1: np.ndarray
    fx: np.ndarray
    fy: np.ndarray
    change: np.ndarray
    v: np.ndarray
    px: np.ndarray
    py: np.ndarray
    best: np.ndarray
    k: np.ndarray
    plan: np.ndarray
    slack: np.ndarray
    e0: np.ndarray
    ev: np.ndarray


class ScreenedLanes(NamedTuple):
    """What :func:`screen_lanes` leaves for :func:`walk_screened`: the ``w`` lanes still to
    walk, ``3 p + a`` for pair ``p`` and first code ``a`` (``lane_ids (3 Q,)``, int64), each
    lane's first-code speed (``lane_speed``, m/s), every lane's hold-backup walk
    (``hold_sq (3 Q,)``, indexed ``3 p + a``: least ``|r(k)|^2``, m^2) and how many
    constraining lanes the row threshold dropped (``dropped``)."""

    lane_ids: np.ndarray
    lane_speed: np.ndarray
    hold_sq: np.ndarray
    w: int
    dropped: int


def new_lanes():  # pragma: no cover - compiled by numba
    """Empty :class:`PlanLanes`."""
    n = 3 * LANE_BLOCK
    return PlanLanes(np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n),
                     np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty((3, n)),
                     np.empty(n), np.empty(n), np.empty(n))


# ----------------------------------------------------------------------------- scalar formulas
def speed_after(v, change, law):  # pragma: no cover - compiled by numba
    """``clip(v + change * step, low, high)``: the environment's speed law for one step."""
    x = v + change * law.step_mps
    x = law.low_mps if x < law.low_mps else x
    return law.high_mps if x > law.high_mps else x


def first_sample(pairs, p, a, law):  # pragma: no cover - compiled by numba
    """Pair ``p`` under first code ``a``: ``(ci, si, ux, uy, v1, px, py)``, the own heading's
    cosine and sine, the intruder's velocity ``u = v_j d_j`` (m/s), the first code's speed
    ``v1 = speed_after(v0, a - 1)`` and the first sample ``p(1) = r + dt (v1 d_i - u)`` (m)."""
    ci, si = pairs.ci[p], pairs.si[p]
    ux = pairs.speed[p] * pairs.cj[p]
    uy = pairs.speed[p] * pairs.sj[p]
    v1 = speed_after(pairs.own_speed[p], a - 1.0, law)
    return ci, si, ux, uy, v1, pairs.r_east[p] + law.dt_s * (v1 * ci - ux), pairs.r_north[p] + law.dt_s * (v1 * si - uy)


def first_is_closest(px, py, ci, si, ux, uy, law):  # pragma: no cover - compiled by numba
    """Whether the first sample ``p(1)`` is every plan's closest: after the first step every
    plan moves ``p(1)`` by sums of steps ``(v d_i - u) dt`` with ``v`` in the envelope, a
    triangle with apex ``p(1)`` and edges along ``(low d_i - u)`` and ``(high d_i - u)``;
    when ``p(1)`` makes a non-negative product with both edges the apex is the triangle's
    point nearest the origin."""
    slow = px * (law.low_mps * ci - ux) + py * (law.low_mps * si - uy) >= 0.0
    fast = px * (law.high_mps * ci - ux) + py * (law.high_mps * si - uy) >= 0.0
    return slow & fast


def stretch_min_sq(px, py, vx, vy, m_max):  # pragma: no cover - compiled by numba
    """``min |P + m V|^2`` over the integers ``m = 1..m_max`` (``m_max >= 1``): the convex
    quadratic's minimum over integers is at the floor or the ceiling of its vertex
    ``-P.V / |V|^2``, clipped to the range."""
    vv = vx * vx + vy * vy
    m = 1.0
    if vv > 0.0:
        m = np.floor(-(px * vx + py * vy) / vv)  # a float: no integer overflow for a tiny |V|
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


def speed_order(speed, law):  # pragma: no cover - compiled by numba
    """A permutation of the pairs that groups them by own speed (a counting sort on steps of
    ``law.step_mps`` above ``law.low_mps``; stable): the lanes of a block then need about the
    same number of speed-changing steps, and a block's walk, which steps until its last lane
    stops, wastes few steps."""
    bins = int((law.high_mps - law.low_mps) / law.step_mps) + 2 if law.step_mps > 0.0 else 1
    key = np.empty(speed.shape[0], dtype=np.int64)
    counts = np.zeros(bins + 1, dtype=np.int64)
    for p in range(speed.shape[0]):
        x = (speed[p] - law.low_mps) / law.step_mps if law.step_mps > 0.0 else 0.0
        key[p] = 0 if not x > 0.0 else (bins - 1 if x >= bins - 1 else int(x))
        counts[key[p] + 1] += 1
    for b in range(bins):
        counts[b + 1] += counts[b]
    order = np.empty(speed.shape[0], dtype=np.int64)
    for p in range(speed.shape[0]):
        order[counts[key[p]]] = p
        counts[key[p]] += 1
    return order


def fill_lanes(pairs, order, start, count, law, lanes):  # pragma: no cover - compiled by numba
    """Lanes ``a count + i`` of :class:`PlanLanes` for the pairs ``order[start + i]``
    (``i < count``) and first codes ``a``: the pair's directions and intruder velocity, the
    first code's speed ``v1 = speed_after(v0, a - 1)`` and the first sample
    ``p(1) = r + dt (v1 d_i - u)``."""
    lci, lsi, lux, luy, lv1, fx, fy = lanes.ci, lanes.si, lanes.ux, lanes.uy, lanes.v1, lanes.fx, lanes.fy
    for a in range(3):
        for i in range(count):
            lane = a * count + i
            lci[lane], lsi[lane], lux[lane], luy[lane], lv1[lane], fx[lane], fy[lane] = first_sample(
                pairs, order[start + i], a, law)


def walk_lanes(lanes, n, law, out, moves):  # pragma: no cover - compiled by numba
    """``out[lane]`` = least ``|r(k)|^2`` over the steps ``k = 1..H`` of each lane's plan: its
    first code's speed ``v1`` over the first step, then changing by ``lanes.change`` (m/s)
    each step. All lanes step together (a loop LLVM vectorises), each only while its speed
    still changes (the speed law's clip makes that a prefix of the steps); from there its
    motion is linear and :func:`stretch_min_sq` takes the rest. ``moves=False``: every
    change is 0, so no speed changes (``v1`` is within the envelope) and no lane steps."""
    dt, low, high = law.dt_s, law.low_mps, law.high_mps
    v, px, py, best, k, change = lanes.v, lanes.px, lanes.py, lanes.best, lanes.k, lanes.change
    ci, si, ux, uy, v1, fx, fy = lanes.ci, lanes.si, lanes.ux, lanes.uy, lanes.v1, lanes.fx, lanes.fy
    for lane in range(n):
        v[lane], px[lane], py[lane], k[lane] = v1[lane], fx[lane], fy[lane], 1.0
        best[lane] = px[lane] * px[lane] + py[lane] * py[lane]
    for _ in range(law.steps - 1 if moves else 0):  # at most H steps, ending when no lane moves
        moving = 0
        for lane in range(n):
            x = v[lane] + change[lane]
            x = low if x < low else x
            nv = high if x > high else x
            step = nv != v[lane]
            qx = px[lane] + dt * (nv * ci[lane] - ux[lane])
            qy = py[lane] + dt * (nv * si[lane] - uy[lane])
            d = qx * qx + qy * qy
            b = best[lane]
            best[lane] = (d if d < b else b) if step else b
            px[lane] = qx if step else px[lane]
            py[lane] = qy if step else py[lane]
            k[lane] += 1.0 if step else 0.0
            v[lane] = nv
            moving += 1 if step else 0
        if moving == 0:
            break
    for lane in range(n):
        tail = stretch_min_sq(px[lane], py[lane], dt * (v[lane] * ci[lane] - ux[lane]),
                              dt * (v[lane] * si[lane] - uy[lane]), law.steps - k[lane])
        b = best[lane]
        out[lane] = tail if k[lane] < law.steps and tail < b else b


def closest_lanes(lanes, n, law, best_backup, separation, slack):  # pragma: no cover - numba
    """``slack[lane]`` = ``sqrt(closest_sq) - separation`` of each lane's first code, with
    ``closest_sq = max_b min_k |r_ab(k)|^2`` over the backups (``best_backup``: the walks
    ``lanes.plan[0..2]`` of decelerate, hold, accelerate) or the code held (``lanes.plan[0]``).
    Branch-free (every case computed, one selected), so that the loop vectorises."""
    fx, fy, ci, si, ux, uy = lanes.fx, lanes.fy, lanes.ci, lanes.si, lanes.ux, lanes.uy
    plan, one_step = lanes.plan, law.steps == 1
    for lane in range(n):
        px, py = fx[lane], fy[lane]
        apex = first_is_closest(px, py, ci[lane], si[lane], ux[lane], uy[lane], law)
        # The max over the backups in the release's order (hold, the backup that moves the own
        # aircraft away along its track first -- r.d_i > 0: the intruder is behind --, the
        # other): equal values have equal bits.
        behind = px * ci[lane] + py * si[lane] > 0.0
        first = plan[2, lane] if behind else plan[0, lane]
        second = plan[0, lane] if behind else plan[2, lane]
        best = plan[1, lane]
        best = first if first > best else best
        best = second if second > best else best
        sq = best if best_backup else plan[0, lane]
        sq = px * px + py * py if one_step or apex else sq
        slack[lane] = math.sqrt(sq if sq > 0.0 else 0.0) - separation


def error_radii(ri, rj, kappa_p, kappa_v, change, cos_gap):  # pragma: no cover - compiled by numba
    """The certified filter's error radii of one pair (:class:`PlanErrors`), from the bound
    rates ``ri``, ``rj`` of observer and intruder, ``kappa`` and the intruder's extra speed
    change (m/s), ``cos_gap = |d_i . d_j|``: ``sqrt(2) (ri + rj) kappa_p`` (m) and
    ``sqrt(dv_i^2 + dv_j^2 + 2 dv_i dv_j cos_gap)`` (m/s), in the order of operations of the
    NumPy reference (:func:`uas_sep_env.filters.certified.plan_errors`), so both give the same
    bits."""
    dvi, dvj = ri * kappa_v, rj * kappa_v + change
    return math.sqrt(2.0) * (ri + rj) * kappa_p, math.sqrt(dvi * dvi + dvj * dvj + 2.0 * dvi * dvj * cos_gap)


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
    clipped to the segment. Branch-free (every case computed, one selected), so that a loop
    over lanes of it vectorises."""
    vv = vx * vx + vy * vy
    # s* = (x - along) / |V| with along = P.V / |V|, x = ev h / sqrt(|V|^2 - ev^2) and
    # h^2 = |P|^2 - along^2, rearranged to take fewer square roots and divisions.
    pv = px * vx + py * vy
    inv = 1.0 / vv
    along = -pv * inv
    perp_sq = px * px + py * py - pv * pv * inv
    turned = along + ev * math.sqrt(perp_sq / (vv * (vv - ev * ev)))
    s = turned if ev > 0.0 and perp_sq > 0.0 else along
    s = 0.0 if s < 0.0 else (duration if s > duration else s)
    s = s if vv > ev * ev else duration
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
    :func:`lower_bound_on_stretch`; equal to it when ``ev = 0``). Branch-free."""
    vv = vx * vx + vy * vy
    s = -(px * vx + py * vy) / vv
    s = 0.0 if s < 0.0 else (duration if s > duration else s)
    s = s if vv > 0.0 else 0.0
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


def certified_lanes(pairs, errors, lane_ids, order, start, n, law, lanes):  # pragma: no cover - numba
    """Lanes ``0..n-1`` of :class:`PlanLanes` for the certified filter's (pair, first code)
    lanes ``lane_ids[order[start + j]]`` (``3 p + a``): directions, intruder velocity, error
    radii, the first code's speed and the start ``r`` (at ``t = 0``, in ``fx, fy``)."""
    lci, lsi, lux, luy, lv1, fx, fy, le0, lev = lanes.ci, lanes.si, lanes.ux, lanes.uy, lanes.v1, lanes.fx, \
        lanes.fy, lanes.e0, lanes.ev
    for lane in range(n):
        code = lane_ids[order[start + lane]]
        p = code // 3
        a = code - 3 * p
        lci[lane], lsi[lane] = pairs.ci[p], pairs.si[p]
        lux[lane], luy[lane] = pairs.speed[p] * pairs.cj[p], pairs.speed[p] * pairs.sj[p]
        lv1[lane] = speed_after(pairs.own_speed[p], a - 1.0, law)
        fx[lane], fy[lane] = pairs.r_east[p], pairs.r_north[p]
        le0[lane], lev[lane] = errors.position_m[p], errors.speed_mps[p]


def bound_lanes(lanes, n, law, out, moves):  # pragma: no cover - compiled by numba
    """``out[lane]``: lower bound on the true separation (m) along each lane's plan over the
    continuous time ``[0, H dt]`` (the first code's speed over the first step, then changing
    by ``lanes.change`` each step): the nominal relative track (piecewise linear: the own
    speed is constant within each step) minus the error radius ``e0 + ev t``; on each step
    while the speed still changes, the track's least distance minus the radius at the step's
    end (:func:`lower_bound_on_step`: at most ``ev dt`` looser), then on the final
    constant-speed stretch exactly (:func:`lower_bound_on_stretch`). All lanes step together
    (a loop LLVM vectorises). ``moves=False``: every change is 0, so no lane steps."""
    dt, low, high, steps = law.dt_s, law.low_mps, law.high_mps, law.steps
    v, px, py, best, k, change = lanes.v, lanes.px, lanes.py, lanes.best, lanes.k, lanes.change
    ci, si, ux, uy, e0, ev = lanes.ci, lanes.si, lanes.ux, lanes.uy, lanes.e0, lanes.ev
    for lane in range(n):
        v[lane], px[lane], py[lane], k[lane], best[lane] = lanes.v1[lane], lanes.fx[lane], lanes.fy[lane], 0.0, \
            math.inf
    for _ in range(steps - 1 if moves else 0):  # steps 0 .. H - 2 at most; the last is the stretch's
        moving = 0
        for lane in range(n):
            vx = v[lane] * ci[lane] - ux[lane]
            vy = v[lane] * si[lane] - uy[lane]
            x = v[lane] + change[lane]
            x = low if x < low else x
            nv = high if x > high else x
            step = nv != v[lane] and k[lane] < steps - 1
            value = lower_bound_on_step(px[lane], py[lane], vx, vy, k[lane] * dt, dt, e0[lane], ev[lane])
            b = best[lane]
            best[lane] = (value if value < b else b) if step else b
            px[lane] = px[lane] + dt * vx if step else px[lane]
            py[lane] = py[lane] + dt * vy if step else py[lane]
            v[lane] = nv if step else v[lane]
            k[lane] += 1.0 if step else 0.0
            moving += 1 if step else 0
        if moving == 0:
            break
    for lane in range(n):
        vx = v[lane] * ci[lane] - ux[lane]
        vy = v[lane] * si[lane] - uy[lane]
        value = lower_bound_on_stretch(px[lane], py[lane], vx, vy, k[lane] * dt, (steps - k[lane]) * dt, e0[lane],
                                       ev[lane])
        b = best[lane]
        out[lane] = value if value < b else b


# ----------------------------------------------------------------------------- array loops
def predictive_rows(pairs, law, best_backup, separation, worst):  # pragma: no cover - numba
    """Each row's slack per first code, ``min_k sqrt(closest_sq) - separation``, lowered into
    ``worst (R, 3)`` (filled with ``+inf`` by the caller).

    ``best_backup``: the pairs are screened first (:func:`screen_lanes`) and only the (pair,
    first code) lanes that can hold their row's minimum are walked (:func:`walk_screened`).
    ``best_backup=False`` (the code held): every lane is walked, in blocks of
    :data:`LANE_BLOCK` pairs grouped by own speed (:func:`speed_order`; the row minimum does
    not depend on the order), one lane per (pair, first code) (:class:`PlanLanes`)."""
    if best_backup:
        screen = screen_lanes(pairs, law, separation, worst)
        walk_screened(pairs, law, separation, worst, screen)
        return
    lanes = new_lanes()
    change, slack, q = lanes.change, lanes.slack, pairs.row.shape[0]
    order = speed_order(pairs.own_speed, law)
    for start in range(0, q, LANE_BLOCK):
        count = min(LANE_BLOCK, q - start)
        n = 3 * count
        fill_lanes(pairs, order, start, count, law, lanes)
        for lane in range(n):  # the first code held
            change[lane] = (lane // count - 1.0) * law.step_mps
        walk_lanes(lanes, n, law, lanes.plan[0], True)
        closest_lanes(lanes, n, law, False, separation, slack)
        for i in range(count):
            p = order[start + i]
            if pairs.constrain[p]:
                for code in range(3):
                    lower_rows(worst, pairs.row[p], code, slack[code * count + i])


def screen_lanes(pairs, law, separation, worst):  # pragma: no cover - compiled by numba
    """The first pass of the best-backup slack. Per (pair ``p``, first code ``a``) of the
    constraining pairs: the first sample ``p(1)`` and the hold backup's walk (constant speed
    from the first step on: one closed form, :func:`stretch_min_sq`), by the operations
    :func:`fill_lanes` and :func:`walk_lanes` do (same bits). A lane's
    ``max_b min_k |r_ab(k)|^2`` lies between its hold walk (one of the backups) and
    ``|p(1)|^2`` (every walk starts from it and only goes down), so it is exactly ``|p(1)|^2``
    where the hold walk is, and where :func:`closest_lanes` takes the first sample (the apex
    case, or ``H = 1``): those lanes' slack is lowered into ``worst`` here. Of the others, a
    lane whose hold walk exceeds its row's least ``|p(1)|^2`` for the code cannot hold the
    row's minimum (the lane of that least first sample has a value at most it) and is
    dropped; the rest are kept for the walk (:class:`ScreenedLanes`). Rows are runs of equal
    ``pairs.row`` (sorted)."""
    dt, q = law.dt_s, pairs.row.shape[0]
    one_step, rest = law.steps == 1, law.steps - 1.0
    first_sq, hold_sq, first_speed = np.empty(3 * q), np.empty(3 * q), np.empty(3 * q)
    exact = np.empty(3 * q, np.bool_)
    for p in range(q):  # each cell ``3 p + a`` as fill_lanes and walk_lanes compute it
        for a in range(3):
            cell = 3 * p + a
            ci, si, ux, uy, v1, px, py = first_sample(pairs, p, a, law)
            u = px * px + py * py
            tail = stretch_min_sq(px, py, dt * (v1 * ci - ux), dt * (v1 * si - uy), rest)
            hold = tail if 1.0 < law.steps and tail < u else u
            first_sq[cell], hold_sq[cell], first_speed[cell] = u, hold, v1
            exact[cell] = one_step | first_is_closest(px, py, ci, si, ux, uy, law) | (hold == u)
    lane_ids, lane_speed = np.empty(3 * q, np.int64), np.empty(3 * q)
    least = np.empty(3)
    w, begin, dropped = 0, 0, 0
    for p in range(q):  # branch-free where the outcome is data (it mispredicts often)
        if p + 1 < q and pairs.row[p + 1] == pairs.row[p]:
            continue
        least[:] = math.inf  # the row's pairs begin..p are all seen
        for t in range(begin, p + 1):
            for a in range(3):
                u = first_sq[3 * t + a] if pairs.constrain[t] else math.inf
                least[a] = u if u < least[a] else least[a]
        for t in range(begin, p + 1):
            counts = pairs.constrain[t]
            for a in range(3):
                cell = 3 * t + a
                u = first_sq[cell]
                known = counts & exact[cell]
                lower_rows(worst, pairs.row[t], a, math.sqrt(u if u > 0.0 else 0.0) - separation if known else math.inf)
                lane_ids[w], lane_speed[w] = cell, first_speed[cell]
                open_lane = counts & (not exact[cell])
                w += 1 if open_lane & (not hold_sq[cell] > least[a]) else 0
                dropped += 1 if open_lane & (hold_sq[cell] > least[a]) else 0
        begin = p + 1
    return ScreenedLanes(lane_ids, lane_speed, hold_sq, w, dropped)


def screened_lanes(pairs, screen, order, start, n, law, lanes):  # pragma: no cover - compiled by numba
    """Lanes ``0..n-1`` of :class:`PlanLanes` for the screened lanes
    ``screen.lane_ids[order[start + j]]`` (``3 p + a``): as :func:`fill_lanes` fills them, and
    the hold backup's walk (``lanes.plan[1]``) from the screen."""
    for lane in range(n):
        code = screen.lane_ids[order[start + lane]]
        p = code // 3
        lanes.ci[lane], lanes.si[lane], lanes.ux[lane], lanes.uy[lane], lanes.v1[lane], lanes.fx[lane], \
            lanes.fy[lane] = first_sample(pairs, p, code - 3 * p, law)
        lanes.plan[1, lane] = screen.hold_sq[code]


def walk_screened(pairs, law, separation, worst, screen):  # pragma: no cover - compiled by numba
    """The second pass of the best-backup slack: the screened lanes (:func:`screen_lanes`) in
    blocks of ``3`` :data:`LANE_BLOCK` grouped by their first-code speed (:func:`speed_order`:
    a block steps until its last lane stops), the decelerate and accelerate backups walked
    (:func:`walk_lanes`), the best backup taken (:func:`closest_lanes`) and lowered into the
    lane's row."""
    lanes = new_lanes()
    change, slack = lanes.change, lanes.slack
    order = speed_order(screen.lane_speed[:screen.w], law)
    for start in range(0, screen.w, 3 * LANE_BLOCK):
        n = min(3 * LANE_BLOCK, screen.w - start)
        screened_lanes(pairs, screen, order, start, n, law, lanes)
        for b in (0, 2):
            for lane in range(n):
                change[lane] = (b - 1.0) * law.step_mps
            walk_lanes(lanes, n, law, lanes.plan[b], True)
        closest_lanes(lanes, n, law, True, separation, slack)
        for lane in range(n):
            code = screen.lane_ids[order[start + lane]]
            p = code // 3
            lower_rows(worst, pairs.row[p], code - 3 * p, slack[lane])


def certified_rows(pairs, errors, law, separation, plans, slack, backup):  # pragma: no cover - numba
    """Each row's certified slack per first code: ``max_b min_k LB_ab,k - separation`` (one
    plan ``(a, b)`` for all the row's pairs), into ``slack (R, 3)`` (``+inf`` by the caller)
    and the maximising backup code into ``backup (R, 3)`` (ties: hold, then decelerate);
    ``plans (9,)``: work array, the current row's least bound per plan. A diverging pair
    (:func:`diverging_bound`) has one bound for every plan; the other counting pairs' bounds
    are taken one lane per (pair, first code) (:func:`bound_lanes`: each lane's bound does not
    depend on its block), in blocks of ``3`` :data:`LANE_BLOCK` lanes grouped by the first
    code's speed (:func:`speed_order`: a block steps until its last lane stops), then reduced
    row by row."""
    lanes = new_lanes()
    change, q = lanes.change, pairs.row.shape[0]
    shortcut = np.empty(q)
    for p in range(q):
        shortcut[p] = diverging_bound(pairs.r_east[p], pairs.r_north[p], pairs.speed[p] * pairs.cj[p],
                                      pairs.speed[p] * pairs.sj[p], pairs.ci[p], pairs.si[p], law,
                                      errors.position_m[p], errors.speed_mps[p])
    lane_ids, lane_speed = np.empty(3 * q, np.int64), np.empty(3 * q)
    w = 0
    for p in range(q):  # one lane per (pair, first code), ``3 p + a``, of the pairs whose plans are bounded
        if pairs.constrain[p] and not shortcut[p] > -math.inf:
            for a in range(3):
                lane_ids[w], lane_speed[w] = 3 * p + a, speed_after(pairs.own_speed[p], a - 1.0, law)
                w += 1
    order = speed_order(lane_speed[:w], law)  # lanes of about one first speed step about as long
    bounds = np.empty((q, NUM_PLANS))
    for start in range(0, w, 3 * LANE_BLOCK):
        n = min(3 * LANE_BLOCK, w - start)
        certified_lanes(pairs, errors, lane_ids, order, start, n, law, lanes)
        for b in range(3):
            for lane in range(n):
                change[lane] = (b - 1.0) * law.step_mps
            bound_lanes(lanes, n, law, lanes.plan[b], b != 1)
        for lane in range(n):
            code = lane_ids[order[start + lane]]
            p = code // 3
            for b in range(3):
                bounds[p, 3 * (code - 3 * p) + b] = lanes.plan[b, lane]
    for p in range(q):
        r = pairs.row[p]
        if p == 0 or pairs.row[p - 1] != r:
            plans[:] = math.inf
        if pairs.constrain[p]:
            certify_pair(p, shortcut[p], bounds, plans)
        if p + 1 == q or pairs.row[p + 1] != r:
            for code in range(3):
                best, arg = plans[3 * code + 1], 1
                for b in (0, 2):
                    value = plans[3 * code + b]
                    if value > best:
                        best, arg = value, b
                slack[r, code] = best - separation
                backup[r, code] = arg


def certify_pair(p, shortcut, bounds, plans):  # pragma: no cover - compiled by numba
    """Lower the row's least bound per plan, ``plans (9,)``, by pair ``p``'s: its lanes' bounds
    ``bounds[p, plan]``, or the diverging pair's one bound ``shortcut`` (``-inf``: none) for
    every plan."""
    for code in range(3):
        for b in (1, 0, 2):
            plan = 3 * code + b
            lower_rows_1d(plans, plan, shortcut if shortcut > -math.inf else bounds[p, plan])


def lower_rows_1d(values, c, value):  # pragma: no cover - compiled by numba
    """``values[c] = min(values[c], value)`` with NaN kept, as torch's ``amin``."""
    current = values[c]
    if current == current and not value >= current:
        values[c] = value


if AVAILABLE:
    # error_model="numpy": a float division by zero gives inf or NaN (the branch-free formulas
    # select around it) instead of raising, and no check blocks vectorisation.
    _jit = numba.njit(cache=True, nogil=True, error_model="numpy")
    _inline = numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")
    speed_after, stretch_min_sq, lower_rows = _inline(speed_after), _inline(stretch_min_sq), _inline(lower_rows)
    first_sample, first_is_closest = _inline(first_sample), _inline(first_is_closest)
    new_lanes, fill_lanes, walk_lanes = _inline(new_lanes), _inline(fill_lanes), _inline(walk_lanes)
    speed_order = _inline(speed_order)
    closest_lanes = _inline(closest_lanes)
    segment_lower_bound, lower_bound_on_stretch = _inline(segment_lower_bound), _inline(lower_bound_on_stretch)
    lower_bound_on_step, diverging_bound = _inline(lower_bound_on_step), _inline(diverging_bound)
    certified_lanes, bound_lanes, certify_pair = _inline(certified_lanes), _inline(bound_lanes), _inline(certify_pair)
    lower_rows_1d, error_radii = _inline(lower_rows_1d), _inline(error_radii)
    screen_lanes, screened_lanes, walk_screened = _inline(screen_lanes), _inline(screened_lanes), _inline(walk_screened)
    predictive_rows, certified_rows = _jit(predictive_rows), _jit(certified_rows)
