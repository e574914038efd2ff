"""The sensing step fused into one CPU pass per airspace row (numba).

:func:`sense_rows` does in one loop over each row's flying aircraft what the torch functions
of :mod:`uas_sep_env.simulator.sensing` do in ~60 operators over ``(B, M, M)`` and ``(Q,)`` tensors:
pairwise squared separations, the in-range pair list ranked nearest first, each owner's
``K`` nearest (intruder ids, nearest separation) and the observation rows. It computes the
same values with the same roundings (two rounded squares and a rounded sum, no fused
multiply-add; ranks by separation, ties in slot order), so its outputs equal the torch
path's exactly; ``tests/test_kernels.py`` checks that on random geometry and whole
episodes. The torch functions stay the reference and serve other devices and machines
without numba.

The kernel allocates nothing per aircraft in Python and touches each output once; it runs on
the calling thread (no parallel section), so per-thread benchmarks stay per thread.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import numpy as np

from uas_sep_env.constants import MAX_SPEED_MPS, MIN_SPEED_MPS, NMAC_DISTANCE_M, SPEED_STEP_MPS, STEP_S
from uas_sep_env.filters.plan_kernel import (
    NUM_PLANS,
    PlanErrors,
    PlanPairs,
    SpeedLaw,
    certified_rows,
    error_radii,
    predictive_rows,
)
from uas_sep_env.simulator.aircraft_kernel import AircraftErrors, no_aircraft_errors, shifted
from uas_sep_env.simulator.draw_kernel import contamination_rate, mix64, uniform_draw
from uas_sep_env.simulator.worst_case_kernel import barrier_at, pair_slack, pair_worst_case

try:  # numba is a dependency, but the package still works (torch path) where it is missing.
    import numba
except ImportError:  # pragma: no cover - exercised only where numba is absent
    numba = None

__all__ = ["AVAILABLE", "KernelThreat", "KernelFilters", "sense_rows", "truth_threat", "mix64", "contamination_rate",
           "uniform_draw"]

AVAILABLE = numba is not None
"""Whether the fused kernel can run here (numba importable)."""

_PLAN_WIDTH = 6
"""Columns of the filters' plan table (:data:`uas_sep_env.simulator.sensing_filter.PLAN_COLUMNS`)."""
_KEPT_COLUMNS = 10
"""Float64 columns kept per pair for the plan kernels: ``r_east, r_north``, own and intruder
speed, both headings' cosines and sines, then (certified) the position and speed error radii."""
_PLAN_BATCH = 1024
"""Kept pairs the pass collects before it runs the plan kernels on them (at the end of a batch
row): the pairs and the kernels' work arrays stay in L2 (one call over all the pairs of a
B = 256 step took ~0.3-0.5 ms more in a step than on the same pairs alone)."""

KernelThreat = tuple[int, np.ndarray, np.ndarray, tuple[float, float], np.ndarray, np.ndarray, np.ndarray, bool]
"""A sensing threat as :func:`sense_rows` takes it: ``(mode, rates, draw_base, (kappa_pos,
kappa_speed), alpha, cos heading, sin heading, hide)`` (mode 0: the truth, with the headings'
cosines and sines for the filters)."""

KernelFilters = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""A chain of safety filters as :func:`sense_rows` takes it: ``(kind (S,) int64, rates (S, 7,
R), law (6,), plans (S, 6) float64)`` (:meth:`uas_sep_env.simulator.sensing_filter.SensingPlan.kernel_filters`)."""


def _grown(values, used, capacity):  # pragma: no cover - compiled by numba
    """``values`` (a list of ``used`` entries) in new storage of ``capacity``."""
    out = np.empty(capacity, values.dtype)
    out[:used] = values[:used]
    return out


def _grown_rows(values, used, capacity):  # pragma: no cover - compiled by numba
    """``values`` ``(C, ·)`` (lists of ``used`` entries) in new storage ``(C, capacity)``."""
    out = np.empty((values.shape[0], capacity), values.dtype)
    out[:, :used] = values[:, :used]
    return out


def _sign(x, one):  # pragma: no cover - compiled by numba
    return (x > 0) * one - (x < 0) * one


def _degraded_slot(a, b, speed_j, own, ci, si, cj, sj, two_dp, signed_dv, alpha, show_zero, one,
                   d_safe_sq):  # pragma: no cover - compiled by numba
    """One pair under the adversarial degradation, as
    :func:`uas_sep_env.filters.degradation.adversarial_observation` computes it (the
    operations of ``pair_kernel._adversarial_arith`` in the same order and dtype): from the
    true relative position ``(a, b) = p_i - p_j`` (m), the intruder's and the own speed (m/s)
    and both headings' cosines and sines, the shown ``p_i - p_j`` and intruder speed, the
    true barrier (which ranks the intruders) and the axis signs."""
    sx = _sign(a, one) + (a == 0) * show_zero
    sy = _sign(b, one) + (b == 0) * show_zero
    rx = a + two_dp * sx
    ry = b + two_dp * sy
    shown_speed = speed_j - signed_dv * _sign(rx * cj + ry * sj, one)
    vx = own * ci - speed_j * cj
    vy = own * si - speed_j * sj
    barrier = ((a * a + b * b) - d_safe_sq) + alpha * (a * vx + b * vy)
    return rx, ry, shown_speed, barrier, sx, sy


def _degraded_own(rx, ry, sx, sy, own, goal, ci, si, signed_dv, dp, direction,
                  one):  # pragma: no cover - compiled by numba
    """The own speed (m/s) and distance to goal (m) shown with the owner's most critical pair."""
    shown_own = own + signed_dv * _sign(rx * ci + ry * si, one)
    shown_goal = goal - dp * _sign(direction * (sx * ci + sy * si), one)
    return shown_own, shown_goal


def _owner_worst_case(observation, intruder_ids, r, i, kept, cos_h, sin_h, half, dv, alpha, one, d_safe_sq, inf,
                      work):  # pragma: no cover - compiled by numba
    """Owner ``i``'s paper worst case over its ``kept`` slots, with the post-hoc kernels'
    per-pair arithmetic (:func:`~uas_sep_env.simulator.worst_case_kernel.pair_worst_case`): each pair's
    worst ``(p_i - p_j, v_j, v_i)`` into ``work[:, u]``; returns the own speed of the first
    least barrier (the observed one where a barrier is NaN) and whether it was taken."""
    own = observation[r, i, 0]
    ci, si = cos_h[r, i], sin_h[r, i]
    best = 0
    lowest = inf
    nan = False
    for u in range(kept):
        base = 4 + u * 5
        j = intruder_ids[r, i, u]
        rx, ry, speed_p, own_p, barrier = pair_worst_case(
            -observation[r, i, base], -observation[r, i, base + 1], observation[r, i, base + 2], own, ci, si,
            cos_h[r, j], sin_h[r, j], half, dv, alpha, one, d_safe_sq)
        work[0, u], work[1, u], work[2, u], work[3, u] = rx, ry, speed_p, own_p
        nan = nan | (barrier != barrier)
        take = (u == 0) | (barrier < lowest)  # the first least (ties to the lower slot)
        best = u if take else best
        lowest = barrier if take else lowest
    marked = not nan
    return (work[3, best] if marked else own), marked


def _write_worst_case(observation, r, i, kept, row_speed, marked, work):  # pragma: no cover - compiled by numba
    """Write owner ``i``'s worst case ``o*`` (from :func:`_owner_worst_case`) over its row."""
    for u in range(kept):
        base = 4 + u * 5
        observation[r, i, base] = -work[0, u]
        observation[r, i, base + 1] = -work[1, u]
        observation[r, i, base + 2] = work[2, u]
    if marked:
        observation[r, i, 0] = row_speed


def _owner_slack(intruder_ids, r, i, kept, cos_h, sin_h, row_speed, coefficients, law, d_safe_sq, inf, work,
                 slack_out, least_out, f, flat):  # pragma: no cover - compiled by numba
    """Each action code's CBF slack and the least barrier of owner ``i`` at its assembled worst
    case (``coefficients``: ``(alpha, lead, cross, curve, decay)``), minima over its pairs
    written into ``slack_out[f, flat]`` / ``least_out[f, flat]``; a NaN makes the owner's
    minimum NaN, as torch's ``amin`` does."""
    alpha, lead, cross, curve, decay = coefficients
    ci, si = cos_h[r, i], sin_h[r, i]
    worst0 = worst1 = worst2 = least = inf
    nan0 = nan1 = nan2 = nan_least = False
    for u in range(kept):
        j = intruder_ids[r, i, u]
        cj, sj = cos_h[r, j], sin_h[r, j]
        rx, ry, speed = work[0, u], work[1, u], work[2, u]
        barrier = barrier_at(rx, ry, speed, row_speed, ci, si, cj, sj, alpha, d_safe_sq)  # assembled state
        s0, s1, s2 = pair_slack(rx, ry, speed, row_speed, ci, si, cj, sj, alpha, barrier, law[5], lead, cross,
                                curve, decay, law, d_safe_sq)
        nan0, nan1, nan2 = nan0 | (s0 != s0), nan1 | (s1 != s1), nan2 | (s2 != s2)
        nan_least = nan_least | (barrier != barrier)
        worst0 = s0 if s0 < worst0 else worst0
        worst1 = s1 if s1 < worst1 else worst1
        worst2 = s2 if s2 < worst2 else worst2
        least = barrier if barrier < least else least
    slack_out[f, flat, 0] = worst0 if not nan0 else np.nan
    slack_out[f, flat, 1] = worst1 if not nan1 else np.nan
    slack_out[f, flat, 2] = worst2 if not nan2 else np.nan
    least_out[f, flat] = least if not nan_least else np.nan


def _keep_plan_pairs(intruder_ids, r, i, kept, cos_h, sin_h, row_speed, work, plan_pairs,
                     cursor):  # pragma: no cover - compiled by numba
    """Owner ``i``'s ``kept`` worst-case pairs (:func:`_owner_worst_case`'s ``work``, the
    assembled own speed ``row_speed``) into ``plan_pairs (8, C)`` from column ``cursor`` on, as
    the predictive filter's plan kernel takes them (float64: ``r*_east, r*_north``, own and
    intruder speed, both headings' cosines and sines); returns the next column."""
    ci, si = cos_h[r, i], sin_h[r, i]
    for u in range(kept):
        j = intruder_ids[r, i, u]
        plan_pairs[0, cursor] = work[0, u]
        plan_pairs[1, cursor] = work[1, u]
        plan_pairs[2, cursor] = row_speed
        plan_pairs[3, cursor] = work[2, u]
        plan_pairs[4, cursor] = ci
        plan_pairs[5, cursor] = si
        plan_pairs[6, cursor] = cos_h[r, j]
        plan_pairs[7, cursor] = sin_h[r, j]
        cursor += 1
    return cursor


def _keep_certified_pairs(observation, intruder_ids, r, i, kept, cos_h, sin_h, rate, settings, plan_pairs,
                          cursor):  # pragma: no cover - compiled by numba
    """Owner ``i``'s ``kept`` pairs as its row shows them (``r = p_i - p_j``, the observed
    speeds, both headings' cosines and sines) into ``plan_pairs (10, C)`` from column ``cursor``
    on, with each pair's error radii (:func:`~uas_sep_env.filters.plan_kernel.error_radii`) from
    the row's bound ``rate`` (``R_max``, the observer's and the intruder's) and the
    certificate's ``settings`` (:data:`_PLAN_WIDTH` floats); returns the next column."""
    ci, si = np.float64(cos_h[r, i]), np.float64(sin_h[r, i])
    own = np.float64(observation[r, i, 0])
    kappa_p, kappa_v, change = settings[3], settings[4], settings[5]
    for u in range(kept):
        base = 4 + u * 5
        j = intruder_ids[r, i, u]
        cj, sj = np.float64(cos_h[r, j]), np.float64(sin_h[r, j])
        plan_pairs[0, cursor] = -np.float64(observation[r, i, base])
        plan_pairs[1, cursor] = -np.float64(observation[r, i, base + 1])
        plan_pairs[2, cursor] = own
        plan_pairs[3, cursor] = observation[r, i, base + 2]
        plan_pairs[4, cursor] = ci
        plan_pairs[5, cursor] = si
        plan_pairs[6, cursor] = cj
        plan_pairs[7, cursor] = sj
        plan_pairs[8, cursor], plan_pairs[9, cursor] = error_radii(rate, rate, kappa_p, kappa_v, change,
                                                                   abs(ci * cj + si * sj))
        cursor += 1
    return cursor


def _kept_plan_pairs(plan_pairs, rows):  # pragma: no cover - compiled by numba
    """The :class:`~uas_sep_env.filters.plan_kernel.PlanPairs` of the kept pairs in the first
    ``len(rows)`` columns of ``plan_pairs``, of flat rows ``rows``, every one constraining."""
    q = rows.shape[0]
    return PlanPairs(rows, plan_pairs[0, :q], plan_pairs[1, :q], plan_pairs[2, :q], plan_pairs[3, :q],
                     plan_pairs[4, :q], plan_pairs[5, :q], plan_pairs[6, :q], plan_pairs[7, :q], np.ones(q, np.bool_))


def _certified_slack(plan_pairs, rows, settings, slack):  # pragma: no cover - compiled by numba
    """The certified filter's slack per code of every flat observer row into ``slack (R N, 3)``
    (already ``+inf``): :func:`~uas_sep_env.filters.plan_kernel.certified_rows` on the kept
    pairs ``plan_pairs (10, Q)`` of flat rows ``rows (Q,)``; its float64 slack is rounded into
    the rows' dtype as it is stored (as the post-hoc stage rounds it)."""
    q = rows.shape[0]
    pairs = _kept_plan_pairs(plan_pairs, rows)
    errors = PlanErrors(plan_pairs[8, :q], plan_pairs[9, :q])
    law = SpeedLaw(SPEED_STEP_MPS, MIN_SPEED_MPS, MAX_SPEED_MPS, STEP_S, int(settings[0]))
    backup = np.empty(slack.shape, np.int64)
    certified_rows(pairs, errors, law, settings[1], np.empty(NUM_PLANS), slack, backup)


def _plan_rows(filters, kept, start, end, n, plan_pairs, plan_rows, slack_out):  # pragma: no cover - numba
    """The plan kernels' filters (predictive, certified) on the kept pairs ``start..end`` of the
    pass, whose columns ``plan_pairs[f, :, :end - start]`` hold (whole batch rows: a row's
    minimum or certificate is over all its pairs, and each pair's plans do not depend on the
    others, so running them in portions gives the same bits)."""
    count = end - start
    for u in range(count):  # flat observation row b * N + i (the stages' slot index)
        plan_rows[u] = kept[0, start + u] * n + kept[1, start + u]
    rows = plan_rows[:count]
    for f in range(filters.kind.shape[0]):
        if filters.kind[f] == 3:
            _plan_slack(plan_pairs[f], rows, filters.plans[f], slack_out[f])
        elif filters.kind[f] == 4:
            _certified_slack(plan_pairs[f], rows, filters.plans[f], slack_out[f])


def _plan_slack(plan_pairs, rows, settings, slack):  # pragma: no cover - compiled by numba
    """The predictive filter's slack per code of every flat observer row into ``slack (R N,
    3)`` (already ``+inf``): :func:`~uas_sep_env.filters.plan_kernel.predictive_rows` on the
    kept pairs in ``plan_pairs`` (:func:`_kept_plan_pairs`) of flat rows ``rows (Q,)``, with
    ``settings`` ``(horizon, separation, best backup, ...)``. The kernel's float64 minimum per
    row is rounded into the rows' dtype as it is lowered; rounding is monotone, so that is the
    rounded minimum."""
    pairs = _kept_plan_pairs(plan_pairs, rows)
    law = SpeedLaw(SPEED_STEP_MPS, MIN_SPEED_MPS, MAX_SPEED_MPS, STEP_S, int(settings[0]))
    predictive_rows(pairs, law, settings[2] != 0.0, settings[1], slack)


def _filter_row(observation, intruder_ids, r, flying, kept_of, m, cos_h, sin_h, filters, f, d_safe_sq,
                one, inf, work, slack_out, least_out, plan_pairs, cursor):  # pragma: no cover - compiled by numba
    """Safety filter ``f`` of a sensing pass's chain (:mod:`uas_sep_env.simulator.sensing_filter`,
    :class:`PassFilters`) on batch row ``r``, whose ``m`` flying aircraft ``flying[:m]`` were
    just written (``kept_of[i]`` intruders kept by owner ``i``; one call per row, as a call
    per owner costs more than its math), while the row is still in cache: per owner, the
    paper's worst case (:func:`_owner_worst_case`); then ``kind`` 1 writes ``o*`` into the
    row, ``kind`` 2 writes each action code's CBF slack and the least barrier into
    ``slack_out[f, r * N + i]`` / ``least_out[f, r * N + i]`` (``+inf`` for every aircraft
    without an intruder), ``kind`` 3 keeps each kept pair's worst case in ``plan_pairs[f]``
    from column ``cursor`` on (the row's first kept pair among those not yet planned) for
    :func:`_plan_slack` (:func:`_plan_rows`), and fills the row's slack and least barrier with
    ``+inf``; ``kind`` 4 keeps each kept pair as the row shows it, with its error radii
    (:func:`_keep_certified_pairs`), for :func:`_certified_slack` (the same ``+inf`` fill).
    ``filters.rates[f, :, r]``: ``(half, dv, alpha, lead, cross, curve, decay)`` of
    the row; ``filters.law``: each code's speed change, the envelope (m/s) and the step (s);
    ``work``: ``(4, K)`` scratch. Branch-free where the outcome is data (owners hold ~1 pair,
    so a data branch mispredicts often)."""
    n = observation.shape[1]
    kind, rates = filters.kind[f], filters.rates
    half, dv, alpha = rates[f, 0, r], rates[f, 1, r], rates[f, 2, r]
    coefficients = (alpha, rates[f, 3, r], rates[f, 4, r], rates[f, 5, r], rates[f, 6, r])
    if kind != 1:
        for s in range(n):  # +inf where nothing constrains an aircraft
            slack_out[f, r * n + s, 0] = inf
            slack_out[f, r * n + s, 1] = inf
            slack_out[f, r * n + s, 2] = inf
            least_out[f, r * n + s] = inf
    if kind == 4:
        for a in range(m):
            i = flying[a]
            cursor = _keep_certified_pairs(observation, intruder_ids, r, i, kept_of[i], cos_h, sin_h,
                                           np.float64(rates[f, 0, r]), filters.plans[f], plan_pairs[f], cursor)
        return
    for a in range(m):
        i = flying[a]
        kept = kept_of[i]
        if kept == 0:
            continue
        row_speed, marked = _owner_worst_case(observation, intruder_ids, r, i, kept, cos_h, sin_h, half, dv, alpha,
                                              one, d_safe_sq, inf, work)
        if kind == 1:
            _write_worst_case(observation, r, i, kept, row_speed, marked, work)
        elif kind == 2:
            _owner_slack(intruder_ids, r, i, kept, cos_h, sin_h, row_speed, coefficients, filters.law, d_safe_sq,
                         inf, work, slack_out, least_out, f, r * n + i)
        else:
            cursor = _keep_plan_pairs(intruder_ids, r, i, kept, cos_h, sin_h, row_speed, work, plan_pairs[f],
                                      cursor)


class Traffic(NamedTuple):
    """The true state of a batch of ``R`` airspace rows of ``N`` flight slots, as the sensing
    pass reads it: ``position`` ``(R, N, 2)`` (m), ``active`` ``(R, N)`` bool, and the own
    block ``speed`` (m/s), ``heading`` (rad), ``to_goal`` (m), ``previous_action`` (m/s),
    ``(R, N)`` each, in one float dtype."""

    position: np.ndarray
    active: np.ndarray
    speed: np.ndarray
    heading: np.ndarray
    to_goal: np.ndarray
    previous_action: np.ndarray


class PassThreat(NamedTuple):
    """The threat the pass writes the rows under (:data:`KernelThreat`, prepared): ``mode``
    (0 the truth, 1 adversarial, 2 R-contamination, 3 uniform), per-batch-row ``rates``,
    the draws' stream bases ``draw_base`` (uint64), ``draw_bits`` / ``draw_scale`` (the
    dtype's mantissa and ``2**-bits``), ``kappa_pos`` (m) / ``kappa_speed`` (m/s),
    ``alpha`` ``(R,)`` (s), the headings' ``cos_h`` / ``sin_h`` ``(R, N)``, ``show_zero``
    (sign shown for an exact zero) and ``direction`` (+1 hides danger, -1 shows it)."""

    mode: int
    rates: np.ndarray
    draw_base: np.ndarray
    draw_bits: int
    draw_scale: float
    kappa_pos: Any
    kappa_speed: Any
    alpha: np.ndarray
    cos_h: np.ndarray
    sin_h: np.ndarray
    show_zero: Any
    direction: Any


class PassFilters(NamedTuple):
    """The chain of safety filters the pass applies (:data:`KernelFilters`): ``kind`` ``(S,)``
    (1 observation filter, 2 CBF, 3 predictive), ``rates`` ``(S, 7, R)``, ``law`` ``(6,)``,
    ``plans`` ``(S, 3)`` (a predictive filter's horizon, separation and best-backup flag)."""

    kind: np.ndarray
    rates: np.ndarray
    law: np.ndarray
    plans: np.ndarray


def _clear_row(observation, intruder_ids, r):  # pragma: no cover - compiled by numba
    """Zero batch row ``r``'s observation rows and mark its intruder slots empty (``-1``)
    before the pass writes them: the pass owns every element of its outputs, so they need no
    filled storage (a separate fill would be a second pass over megabytes at ``B = 256``;
    a row cleared here is still in cache when it is written)."""
    for s in range(observation.shape[1]):
        for c in range(observation.shape[2]):
            observation[r, s, c] = 0
        for j in range(intruder_ids.shape[2]):
            intruder_ids[r, s, j] = -1


def _own_block(observation, traffic, aircraft, r, flying, east_of, one):  # pragma: no cover - compiled by numba
    """Write the own block of batch row ``r`` (zeros for slots not flying; a flying
    aircraft's shown velocity under ``aircraft``, :class:`AircraftErrors`) and list its
    flying slots in ``flying`` (their east positions in ``east_of``); returns their number."""
    m = 0
    zero = one - one
    for s in range(traffic.active.shape[1]):
        flag = one if traffic.active[r, s] else zero
        observation[r, s, 0] = traffic.speed[r, s] * flag
        observation[r, s, 1] = traffic.heading[r, s] * flag
        if aircraft.shows_velocity and traffic.active[r, s]:
            observation[r, s, 0] = aircraft.speed_mps[r, s]
            observation[r, s, 1] = aircraft.heading_rad[r, s]
        observation[r, s, 2] = traffic.to_goal[r, s] * flag
        observation[r, s, 3] = traffic.previous_action[r, s] * flag
        if traffic.active[r, s]:
            flying[m] = s
            east_of[m] = traffic.position[r, s, 0]
            m += 1
    return m


def _sweep_pairs(position, r, m, flying, east_of, by_east, range_m, range_sq, found, found_slot,
                 found_sq):  # pragma: no cover - compiled by numba
    """File every in-range pair of the ``m`` flying slots of row ``r`` under both owners
    (``found[i]`` intruders of owner ``i`` so far, their slots and squared separations).

    Sweep in east order: a pair at least the range apart in east is out of range (then
    dx^2 >= range^2, and rounding is monotone), so each aircraft only meets the ones inside
    its east window. Separations are symmetric bit for bit (negation is exact), so each
    unordered pair is computed once."""
    if m > 0:
        by_east[0] = flying[0]
    for a in range(1, m):  # insertion sort of the flying slots by east (m is small)
        slot = by_east[a] = flying[a]
        east = east_of[a]
        w = a
        while w > 0 and east_of[w - 1] > east:
            east_of[w] = east_of[w - 1]
            by_east[w] = by_east[w - 1]
            w -= 1
        east_of[w] = east
        by_east[w] = slot
    for a in range(m):
        i = by_east[a]
        east_i = position[r, i, 0]
        north_i = position[r, i, 1]
        for b in range(a + 1, m):
            j = by_east[b]
            if np.float64(position[r, j, 0] - east_i) >= range_m:
                break
            east = position[r, j, 0] - east_i
            north = position[r, j, 1] - north_i
            east_sq = east * east
            north_sq = north * north
            sq = east_sq + north_sq
            if sq < range_sq:
                found_slot[i, found[i]] = j
                found_sq[i, found[i]] = sq
                found[i] += 1
                found_slot[j, found[j]] = i
                found_sq[j, found[j]] = sq
                found[j] += 1


def _rank_found(c, near_slot, near_sq):  # pragma: no cover - compiled by numba
    """Insertion sort of an owner's ``c`` intruders by (separation, slot): the torch path's
    stable order."""
    for u in range(1, c):
        sq = near_sq[u]
        j = near_slot[u]
        w = u
        while w > 0 and (near_sq[w - 1] > sq or (near_sq[w - 1] == sq and near_slot[w - 1] > j)):
            near_sq[w] = near_sq[w - 1]
            near_slot[w] = near_slot[w - 1]
            w -= 1
        near_sq[w] = sq
        near_slot[w] = j


def _append_pairs(pairs, pair_sq, kept, r, i, c, k, near_slot, near_sq, q, q_kept):  # pragma: no cover - numba
    """Append owner ``i``'s ``c`` ranked pairs to the pair list (``pairs`` rows: batch row,
    owner, intruder, rank) and its first ``k`` to the kept list (batch row, owner, rank);
    returns the new lengths ``(q, q_kept)``."""
    for u in range(c):
        pairs[0, q] = r
        pairs[1, q] = i
        pairs[2, q] = near_slot[u]
        pairs[3, q] = u
        pair_sq[q] = near_sq[u]
        q += 1
        if u < k:
            kept[0, q_kept] = r
            kept[1, q_kept] = i
            kept[2, q_kept] = u
            q_kept += 1
    return q, q_kept


def _uniform_slot(observation, threat, r, i, u, base, own_east, own_north, pair_draw):  # pragma: no cover - numba
    """The uniform model on kept slot ``u`` of owner ``i``: 3 draws for the pair;
    ``p_i - p_j`` moves by ``e_i - e_j``, the intruder speed by its own error."""
    position_rate, speed_rate = threat.rates[0, r], threat.rates[1, r]
    code = np.uint64((i + 1) * 4096 + u) * np.uint64(3)
    for d in range(3):
        pair_draw[d] = uniform_draw(threat.draw_base[r], code + np.uint64(d + 1), threat.draw_bits, threat.draw_scale)
    rx = (-observation[r, i, base] + own_east) - pair_draw[0] * position_rate
    ry = (-observation[r, i, base + 1] + own_north) - pair_draw[1] * position_rate
    observation[r, i, base] = -rx
    observation[r, i, base + 1] = -ry
    observation[r, i, base + 2] = observation[r, i, base + 2] + pair_draw[2] * speed_rate


def _degradation_rates(threat, r, i, one):  # pragma: no cover - compiled by numba
    """``(2 d R kappa_p, d R kappa_v, R kappa_p)`` of owner ``i``'s row: the batch row's for the
    adversarial model; for R-contamination (``rates[0]`` holds ``R``), hit with probability
    ``R`` by one draw."""
    if threat.mode == 2:
        return contamination_rate(threat.draw_base[r], i, threat.draw_bits, threat.draw_scale, threat.rates[0, r],
                                  threat.kappa_pos, threat.kappa_speed, threat.direction, one)
    return threat.rates[0, r], threat.rates[1, r], threat.rates[2, r]


def _sense_owner(observation, intruder_ids, traffic, threat, aircraft, r, i, kept, near_slot, one, d_safe_sq,
                 own_draw, pair_draw):  # pragma: no cover - compiled by numba
    """Write owner ``i``'s ``kept`` nearest intruders into its row, under the threat (or the
    per-aircraft errors ``aircraft``)."""
    position, speed = traffic.position, traffic.speed
    degrade = threat.mode == 1 or threat.mode == 2  # the adversarial model, or R-contamination
    noise = threat.mode == 3  # the uniform model: 4 draws for the owner (position error, speed, goal)
    zero = one - one
    own_east = own_north = zero
    if noise:
        for d in range(4):
            own_draw[d] = uniform_draw(threat.draw_base[r], np.uint64(i * 4 + d + 1), threat.draw_bits,
                                       threat.draw_scale)
        own_east, own_north = own_draw[0] * threat.rates[0, r], own_draw[1] * threat.rates[0, r]
    own, goal = speed[r, i], traffic.to_goal[r, i]
    ci, si = threat.cos_h[r, i] if degrade else zero, threat.sin_h[r, i] if degrade else zero
    two_dp, signed_dv, dp = _degradation_rates(threat, r, i, one) if degrade else (zero, zero, zero)
    # The intruder with the least true barrier (first in slot order on ties) moves the own
    # block; a NaN barrier keeps it (torch's amin is NaN then).
    least, shown_own, shown_goal, marked, nan = own, own, goal, False, False
    east_i = position[r, i, 0]
    north_i = position[r, i, 1]
    for u in range(kept):
        j = near_slot[u]
        intruder_ids[r, i, u] = j
        base = 4 + u * 5
        observation[r, i, base] = position[r, j, 0] - east_i
        observation[r, i, base + 1] = position[r, j, 1] - north_i
        observation[r, i, base + 2] = speed[r, j]
        observation[r, i, base + 3] = traffic.heading[r, j]
        observation[r, i, base + 4] = one
        if aircraft.shifts_position:
            e = aircraft.position_error_m
            observation[r, i, base] = shifted(observation[r, i, base], e[r, i, 0], e[r, j, 0])
            observation[r, i, base + 1] = shifted(observation[r, i, base + 1], e[r, i, 1], e[r, j, 1])
        if aircraft.shows_velocity:
            observation[r, i, base + 2] = aircraft.speed_mps[r, j]
            observation[r, i, base + 3] = aircraft.heading_rad[r, j]
        if noise:
            _uniform_slot(observation, threat, r, i, u, base, own_east, own_north, pair_draw)
        if degrade:
            rx, ry, shown_speed, barrier, sx, sy = _degraded_slot(
                -observation[r, i, base], -observation[r, i, base + 1], speed[r, j], own, ci, si,
                threat.cos_h[r, j], threat.sin_h[r, j], two_dp, signed_dv, threat.alpha[r], threat.show_zero, one,
                d_safe_sq)
            observation[r, i, base] = -rx
            observation[r, i, base + 1] = -ry
            observation[r, i, base + 2] = shown_speed
            nan = nan or barrier != barrier
            if not marked or barrier < least:
                least, marked = barrier, True
                shown_own, shown_goal = _degraded_own(rx, ry, sx, sy, own, goal, ci, si, signed_dv, dp,
                                                      threat.direction, one)
    if degrade and marked and not nan:
        observation[r, i, 0] = shown_own
        observation[r, i, 2] = shown_goal
    if noise:
        observation[r, i, 0] = observation[r, i, 0] + own_draw[2] * threat.rates[1, r]
        observation[r, i, 2] = observation[r, i, 2] + own_draw[3] * threat.rates[0, r]


def _sense_rows(traffic, range_m, range_sq, one, k, observation, intruder_ids, threat, aircraft, d_safe_sq,
                filters, slack_out, least_out):  # pragma: no cover - compiled by numba
    """The fused pass (:func:`sense_rows`): per batch row, the own block, the in-range pairs,
    each owner's ``k`` nearest under the threat, then the chain of safety filters."""
    rows, n = traffic.active.shape
    kept_of = np.zeros(n, np.int64)  # per owner slot of the row being sensed: intruders kept
    inf = one * np.float32(np.inf)  # +inf in the dtype
    filter_work = np.empty((4, max(k, 1)), observation.dtype)  # the filters' scratch (_filter_row)
    own_draw = np.zeros(4, observation.dtype)  # draws rounded to the rows' dtype, as stored there
    pair_draw = np.zeros(3, observation.dtype)
    if intruder_ids.size == 0 and rows * n * k > 0:
        intruder_ids = np.empty((rows, n, k), np.int64)  # each row cleared below
    nearest_sq_m2 = np.full((rows, n), np.inf, traffic.position.dtype)
    # Output lists sized for a typical picture and doubled when full (sizing them for every
    # possible pair would map megabytes per call that the allocator then hands back).
    capacity = max(64, rows * 16)
    pairs = np.empty((4, capacity), np.int64)
    pair_sq = np.empty(capacity, traffic.position.dtype)
    kept = np.empty((4, capacity), np.int64)
    planning = False  # a predictive filter keeps each kept pair's worst case, a certified one each pair
    for f in range(filters.kind.shape[0]):
        planning = planning or filters.kind[f] >= 3
    # The kept pairs since the plan kernels last ran (a row adds at most n k of them).
    plan_pairs = np.empty((filters.kind.shape[0] if planning else 0, _KEPT_COLUMNS,
                           _PLAN_BATCH + n * k if planning else 0))
    plan_rows = np.empty(_PLAN_BATCH + n * k if planning else 0, np.int64)
    planned = 0  # kept pairs already planned
    flying = np.empty(n, np.int64)
    east_of = np.empty(n, traffic.position.dtype)
    by_east = np.empty(n, np.int64)
    # Per owner slot: in-range intruders found so far (slot, squared separation).
    found = np.zeros(n, np.int64)
    found_slot = np.empty((n, n), np.int64)
    found_sq = np.empty((n, n), traffic.position.dtype)
    q = 0
    q_kept = 0
    for r in range(rows):
        _clear_row(observation, intruder_ids, r)
        m = _own_block(observation, traffic, aircraft, r, flying, east_of, one)
        _sweep_pairs(traffic.position, r, m, flying, east_of, by_east, range_m, range_sq, found, found_slot, found_sq)
        pairs_in_row = 0
        for a in range(m):
            pairs_in_row += found[flying[a]]
        if q + pairs_in_row > capacity:
            capacity = max(2 * capacity, q + pairs_in_row)
            pairs, kept = _grown_rows(pairs, q, capacity), _grown_rows(kept, q_kept, capacity)
            pair_sq = _grown(pair_sq, q, capacity)
        row_start = q_kept - planned  # the row's first kept pair in plan_pairs
        for a in range(m):
            i = flying[a]
            c = found[i]
            found[i] = 0
            kept_of[i] = c if c < k else k
            _rank_found(c, found_slot[i], found_sq[i])
            q, q_kept = _append_pairs(pairs, pair_sq, kept, r, i, c, k, found_slot[i], found_sq[i], q, q_kept)
            _sense_owner(observation, intruder_ids, traffic, threat, aircraft, r, i, kept_of[i], found_slot[i], one,
                         d_safe_sq, own_draw, pair_draw)
            if c > 0:
                nearest_sq_m2[r, i] = found_sq[i, 0]
        # The chain of safety filters, in order, on the row as written so far (still in cache).
        for f in range(filters.kind.shape[0]):
            _filter_row(observation, intruder_ids, r, flying, kept_of, m, threat.cos_h, threat.sin_h, filters, f,
                        d_safe_sq, one, inf, filter_work, slack_out, least_out, plan_pairs, row_start)
        if planning and (q_kept - planned >= _PLAN_BATCH or r + 1 == rows):
            _plan_rows(filters, kept, planned, q_kept, n, plan_pairs, plan_rows, slack_out)
            planned = q_kept
    pairs, kept = pairs[:, :q].copy(), kept[:, :q_kept].copy()  # few output blocks: returning an array costs ~0.5 us
    for u in range(q_kept):  # flat observation row b * N + i (the stages' slot index)
        kept[3, u] = kept[0, u] * n + kept[1, u]
    return pairs, pair_sq[:q].copy(), kept, nearest_sq_m2, intruder_ids


@functools.lru_cache(maxsize=4)
def _no_threat(dtype: np.dtype) -> KernelThreat:
    """The ``threat`` argument that asks for the truth (no coefficient rows)."""
    empty = np.zeros((3, 0), dtype)
    return 0, empty, np.zeros(0, np.int64), (0.0, 0.0), np.zeros(0, dtype), empty, empty, True


def truth_threat(cos_h: np.ndarray, sin_h: np.ndarray) -> KernelThreat:
    """The ``threat`` argument of a pass that writes the truth but carries the headings'
    cosines and sines ``(R, N)`` (for ``filters``)."""
    return (*_no_threat(cos_h.dtype)[:5], cos_h, sin_h, True)


@functools.lru_cache(maxsize=4)
def _no_filters(dtype: np.dtype) -> KernelFilters:
    """The ``filters`` argument of a pass without safety filters."""
    return np.zeros(0, np.int64), np.zeros((0, 7, 0), dtype), np.zeros(6, dtype), np.zeros((0, _PLAN_WIDTH))


@functools.lru_cache(maxsize=16)
def _range_constants(range_m: float, dtype: np.dtype) -> tuple[float, np.generic, np.generic]:
    """The range, its square in ``dtype`` (as torch compares) and 1 in ``dtype``."""
    return range_m, dtype.type(range_m * range_m), dtype.type(1.0)


if AVAILABLE:
    _grown = numba.njit(cache=True, nogil=True)(_grown)
    _grown_rows = numba.njit(cache=True, nogil=True)(_grown_rows)
    _keep_plan_pairs = numba.njit(cache=True, nogil=True, boundscheck=False, inline="always")(_keep_plan_pairs)
    _kept_plan_pairs = numba.njit(cache=True, nogil=True, inline="always")(_kept_plan_pairs)
    _plan_slack = numba.njit(cache=True, nogil=True)(_plan_slack)
    _keep_certified_pairs = numba.njit(cache=True, nogil=True, boundscheck=False, inline="always")(
        _keep_certified_pairs)
    _certified_slack = numba.njit(cache=True, nogil=True)(_certified_slack)
    _plan_rows = numba.njit(cache=True, nogil=True)(_plan_rows)
    _sign = numba.njit(cache=True, nogil=True)(_sign)
    _degraded_slot = numba.njit(cache=True, nogil=True)(_degraded_slot)
    _degraded_own = numba.njit(cache=True, nogil=True)(_degraded_own)
    _owner_worst_case = numba.njit(cache=True, nogil=True, boundscheck=False, inline="always")(_owner_worst_case)
    _write_worst_case = numba.njit(cache=True, nogil=True, boundscheck=False, inline="always")(_write_worst_case)
    _owner_slack = numba.njit(cache=True, nogil=True, boundscheck=False, inline="always")(_owner_slack)
    _filter_row = numba.njit(cache=True, nogil=True, boundscheck=False)(_filter_row)
    _clear_row = numba.njit(cache=True, nogil=True, boundscheck=False)(_clear_row)
    _own_block = numba.njit(cache=True, nogil=True, boundscheck=False, inline="always")(_own_block)
    _sweep_pairs = numba.njit(cache=True, nogil=True, boundscheck=False, inline="always")(_sweep_pairs)
    _rank_found = numba.njit(cache=True, nogil=True, boundscheck=False, inline="always")(_rank_found)
    _append_pairs = numba.njit(cache=True, nogil=True, boundscheck=False, inline="always")(_append_pairs)
    _uniform_slot = numba.njit(cache=True, nogil=True, boundscheck=False, inline="always")(_uniform_slot)
    _degradation_rates = numba.njit(cache=True, nogil=True, inline="always")(_degradation_rates)
    _sense_owner = numba.njit(cache=True, nogil=True, boundscheck=False, inline="always")(_sense_owner)
    _compiled = numba.njit(cache=True, nogil=True, boundscheck=False)(_sense_rows)
else:  # pragma: no cover
    _compiled = None


def _checked_aircraft(aircraft: AircraftErrors | None, shape: tuple[int, ...], dtype: np.dtype,
                      threat: KernelThreat | None) -> AircraftErrors:
    """``aircraft`` checked against the rows sensed (``shape`` ``(R, N)``), or the empty record."""
    if aircraft is None:
        return _no_aircraft(dtype)
    if threat is not None and threat[0] != 0:
        raise ValueError("per-aircraft errors are applied with the truth's threat (mode 0) only")
    arrays = (aircraft.position_error_m, aircraft.speed_mps, aircraft.heading_rad)
    if (arrays[0].shape != (*shape, 2) or arrays[1].shape != shape or arrays[2].shape != shape
            or any(a.dtype != dtype for a in arrays)):
        raise ValueError(f"aircraft errors need ({shape[0]}, {shape[1]}, 2) and ({shape[0]}, {shape[1]}) {dtype} "
                         f"arrays, got {[(a.shape, str(a.dtype)) for a in arrays]}")
    return AircraftErrors(*arrays, bool(aircraft.shifts_position), bool(aircraft.shows_velocity))


@functools.lru_cache(maxsize=4)
def _no_aircraft(dtype: np.dtype) -> AircraftErrors:
    return no_aircraft_errors(dtype)


def _assessment_arrays(assessed: tuple[np.ndarray, np.ndarray] | None, num_filters: int, numel: int,
                       dtype: np.dtype) -> tuple[np.ndarray, np.ndarray]:
    """The ``(S, R N, 3)`` slack and ``(S, R N)`` least-barrier arrays a pass writes into:
    ``assessed`` (checked) or new ones."""
    if assessed is None:
        return np.empty((num_filters, numel, 3), dtype), np.empty((num_filters, numel), dtype)
    slack, least = assessed
    if slack.shape != (num_filters, numel, 3) or least.shape != (num_filters, numel):
        raise ValueError(f"assessed needs ({num_filters}, {numel}, 3) and ({num_filters}, {numel}) arrays")
    return slack, least


def sense_rows(position: np.ndarray, active: np.ndarray, speed: np.ndarray, heading: np.ndarray,
               to_goal: np.ndarray, previous_action: np.ndarray, range_m: float, k: int,
               observation: np.ndarray, intruder_ids: np.ndarray,
               threat: KernelThreat | None = None,
               filters: KernelFilters | None = None,
               assessed: tuple[np.ndarray, np.ndarray] | None = None,
               aircraft: AircraftErrors | None = None) -> tuple[Any, ...]:
    """Fill one batch of observation rows and return its in-range pair list.

    Args:
        position: ``(R, N, 2)`` east/north positions (m), float32 or float64.
        active: ``(R, N)`` bool, aircraft flying.
        speed, heading, to_goal, previous_action: ``(R, N)`` own-block values (m/s, rad,
            m, m/s) in ``position``'s dtype.
        range_m: Sensing range (m); pairs whose squared separation is below its square (in
            ``position``'s dtype, as torch compares) are in range.
        k: Intruder slots per observation row.
        observation: ``(R, N, 4 + 5k)``, any contents: every element is written in place
            (layout of :class:`~uas_sep_env.layout.ObservationLayout`; empty slots and
            aircraft not flying are zeros).
        intruder_ids: ``(R, N, k)`` int64, any contents: every element is written in place
            (the flight slot in each intruder slot, ``-1`` where empty); an empty array asks
            the kernel to allocate the table.
        threat: Write the rows under a threat model instead of the truth
            (:class:`uas_sep_env.simulator.sensing_threat.SensingThreat`), a :data:`KernelThreat` in
            ``position``'s dtype. ``mode`` 1, the adversarial model: ``rates`` ``(3, R)``
            per batch row ``(2 d R kappa_p, d R kappa_v, R kappa_p)``; 2, R-contamination:
            ``rates[0]`` holds ``R`` and each observation row is hit with probability ``R``
            (:func:`contamination_rate`, stream bases ``draw_base``, bounds ``kappa``); both
            rank intruders with ``alpha`` ``(R,)`` (``alpha_s``) and the headings' cosines
            and sines taken by torch (as the post-hoc stage takes them); 3, the uniform model:
            ``rates`` ``(2, R)`` ``(R kappa_p, R kappa_v)`` scale :func:`uniform_draw` noise.
            Everything else (pairs, ids, separations) is the truth's.
        filters: After the threat (if any), a chain of safety filters on each owner's row as
            written so far (:mod:`uas_sep_env.simulator.sensing_filter`): ``kind`` 1, the observation
            filter (``o*`` written into the row), 2, the CBF assessment (slack and least
            barrier returned), 3, the predictive filter's (slack returned; its least barrier
            ``+inf``): each kept pair's worst case kept as the row is written, the plans run
            on portions of whole rows (:data:`_PLAN_BATCH`), 4, the certified filter's (the
            same, on the pairs as the rows show them, with their error radii); ``rates[s]``
            ``(7, R)`` per batch row ``(2 R_max kappa_p, R_max kappa_v, alpha_s, 2 dt +
            alpha_s, alpha_s dt, dt^2 + alpha_s dt, 1 - gamma)`` (a certified filter: ``R_max``
            in the first row); ``law`` ``(-2.57, 0, 2.57, 7.5, 36, dt)``; ``plans[s]`` the
            filter's :data:`~uas_sep_env.simulator.sensing_filter.PLAN_COLUMNS`. Needs the
            headings' cosines and sines in ``threat`` (mode 0 for the truth).
        assessed: With ``filters``, the ``(S, R N, 3)`` and ``(S, R N)`` arrays to write the
            assessments into (default new ones).
        aircraft: Per-aircraft errors (:class:`~uas_sep_env.simulator.aircraft_kernel.AircraftErrors`,
            ``(R, N, ...)`` arrays in ``position``'s dtype) the rows are written under, with
            the truth's ``threat`` (mode 0): every observer's slot for ``j`` shows ``rel~ +
            (e_j - e_i)`` and ``j``'s shown velocity, ``j``'s own row that velocity; the
            headings' cosines and sines in ``threat`` must then be the shown headings'.

    Returns:
        ``(row, own_slot, intruder_slot, separation_sq_m2, rank)``, ``(Q,)`` arrays of every
        in-range ordered pair sorted by row, owner slot and separation (nearest first), as
        :func:`uas_sep_env.simulator.sensing.in_range_pairs` returns them; then ``(row, own_slot,
        rank, row * N + own_slot)`` of the kept pairs (``rank < k``), as
        :func:`uas_sep_env.simulator.sensing.kept_pairs` (and their flat observation row); then the
        ``(R, N)`` nearest in-range squared separation (m^2, ``inf`` if none; the caller
        takes the square root with torch, whose CPU sqrt is not always correctly rounded, so
        both paths round alike) and the ``(R, N, k)`` intruder ids; then, with ``filters``,
        ``(slack (S, R N, 3), least barrier (S, R N))`` of each filter (``+inf`` where no
        intruder is kept; an observation filter's entries are left undefined), else ``None``.
    """
    if _compiled is None:
        raise RuntimeError("the fused sensing kernel needs numba (pip install numba)")
    dtype = position.dtype.type
    aircraft = _checked_aircraft(aircraft, active.shape, position.dtype, threat)
    mode, rates, draw_base, kappa, alpha, cos_h, sin_h, hide = _no_threat(position.dtype) if threat is None else threat
    if filters is not None and cos_h.shape != active.shape:
        raise ValueError("filtering needs the headings' cosines and sines")
    kind, filter_rates, law, plans = _no_filters(position.dtype) if filters is None else filters
    num_filters, numel = kind.shape[0], active.size
    if filters is not None and (filter_rates.shape != (num_filters, 7, active.shape[0]) or law.shape != (6,)
                                or plans.shape != (num_filters, _PLAN_WIDTH) or plans.dtype != np.float64):
        raise ValueError(f"filters need rates ({num_filters}, 7, {active.shape[0]}), law (6,) and float64 plans "
                         f"({num_filters}, {_PLAN_WIDTH}), got {filter_rates.shape}, {law.shape} and {plans.shape}")
    slack, least = _assessment_arrays(None if filters is None else assessed, num_filters, numel, position.dtype)
    bits = 53 if position.dtype == np.float64 else 24
    prepared = PassThreat(mode, rates, draw_base.view(np.uint64), bits, 2.0 ** -bits, dtype(kappa[0]), dtype(kappa[1]),
                          alpha, cos_h, sin_h, dtype(1.0 if hide else 0.0), dtype(1.0 if hide else -1.0))
    pair_ints, pair_sq, kept, nearest_sq, ids = _compiled(
        Traffic(position, active, speed, heading, to_goal, previous_action),
        *_range_constants(float(range_m), position.dtype), k, observation, intruder_ids, prepared, aircraft,
        dtype(NMAC_DISTANCE_M**2), PassFilters(kind, filter_rates, law, plans), slack, least)
    row, own, intruder, rank = pair_ints
    assessed = None if filters is None else (slack, least)
    return (row, own, intruder, pair_sq, rank, *kept, nearest_sq, ids, assessed)
