"""The per-pair math of the adversarial degradation (and the R-contamination model built on
it), the uniform model (their SplitMix64 draws included: wrapping integer arithmetic, exact),
the paper's worst case, the CBF slack and the action choice fused into a few CPU passes over
the valid pairs (numba).

The torch functions of :mod:`~uas_sep_env.filters.degradation`,
:mod:`~uas_sep_env.filters.worst_case` and :mod:`~uas_sep_env.filters.cbf` are the
definition and run everywhere; on the CPU they spend ~100 small operators per call over the
``Q`` valid pairs. Here each call is: one gather pass (the pairs' columns out of the rows),
torch's ``cos``/``sin`` of the gathered headings (the one transcendental input; torch's
vectorised functions are not libm's, and they are elementwise and position-independent, so
one call over both headings gives :class:`~uas_sep_env.filters.pairs.PairList`'s values
exactly), branch-free arithmetic loops over contiguous arrays (which LLVM vectorises), and one
pass per row for the segment minimum and the writes.

The kernels do the same arithmetic in the same order, in the observation's dtype, with the same
roundings (every product and sum rounded on its own, no fused multiply-add; per-call
coefficients such as ``2 R kappa_p`` prepared as the torch functions prepare them), so their
outputs equal the torch path's (``tests/filters/test_pair_kernel.py`` checks that on random
geometry, on edge values and on whole episodes). Segment minima propagate NaN as torch's
``scatter_reduce(amin)`` does.

The kernels share compiled helpers, so they live in one module: numba's on-disk cache
(``cache=True``) does not notice when a jitted function called from another file changes.

Parameters reach a kernel as ``(values, mode)``: mode 0, one value for every pair; mode 1,
one per batch row (indexed by the pair's group). They are expanded to ``(Q,)`` once per call
so the arithmetic loops read contiguous arrays.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from uas_sep_env.simulator.draw_kernel import AVAILABLE, numba
from uas_sep_env.simulator.draw_kernel import contamination_rate as _contamination_rate
from uas_sep_env.simulator.draw_kernel import mix64 as _mix64
from uas_sep_env.simulator.draw_kernel import uniform_draw as _uniform_draw_one
from uas_sep_env.simulator.worst_case_kernel import cbf_slack, first_minima, paper_worst_case, write_rows

__all__ = ["AVAILABLE", "COLUMNS", "Scratch", "gather_pairs", "adversarial_pairs",
           "stream_bases", "uniform_pairs", "paper_worst_case_pairs", "cbf_slack_pairs", "decide_actions",
           "rows_are_clean"]

COLUMNS = ("own_size", "intruder_size", "rel_east", "rel_north", "speed", "own speed",
           "distance_to_goal", "own heading", "heading")
"""Meaning of the int64 ``columns`` array every kernel takes (intruder columns within a slot,
own columns within a row)."""


# ----------------------------------------------------------------------------- helpers
def _expand(values, mode, group, out):  # pragma: no cover - compiled by numba
    q = out.shape[0]
    if mode == 0:
        v = values[0]
        for p in range(q):
            out[p] = v
    else:
        for p in range(q):
            out[p] = values[group[p]]


def _gather(flat, width, row, slot, columns, values, headings):  # pragma: no cover - numba
    own_size, intruder_size = columns[0], columns[1]
    c_east, c_north, c_speed = columns[2], columns[3], columns[4]
    c_own_speed, c_goal, c_own_heading, c_heading = columns[5], columns[6], columns[7], columns[8]
    for p in range(row.shape[0]):
        own = row[p] * width
        base = own + own_size + slot[p] * intruder_size
        values[0, p] = -flat[base + c_east]
        values[1, p] = -flat[base + c_north]
        values[2, p] = flat[base + c_speed]
        values[3, p] = flat[own + c_own_speed]
        values[4, p] = flat[own + c_goal]
        headings[0, p] = flat[own + c_own_heading]
        headings[1, p] = flat[base + c_heading]


# ----------------------------------------------------------------------------- degradation
def _adversarial_arith(values, ci, si, cj, sj, two_dp, signed_dv, dp, alpha, show_zero,
                       direction, one, d_safe_sq, out):  # pragma: no cover - compiled by numba
    """Branch-free per-pair math (vectorised by LLVM); ``show_zero`` is 1 for hide_danger
    (``sign(0) = +1``), 0 for show_danger (``sign(0) = 0``)."""
    re, rn, speed, own, goal = values[0], values[1], values[2], values[3], values[4]
    for p in range(re.shape[0]):
        a = re[p]
        b = rn[p]
        sx = ((a > 0) * one - (a < 0) * one) + (a == 0) * show_zero
        sy = ((b > 0) * one - (b < 0) * one) + (b == 0) * show_zero
        shift = two_dp[p]
        rx = a + shift * sx
        ry = b + shift * sy
        out[0, p] = rx
        out[1, p] = ry
        t = rx * cj[p] + ry * sj[p]
        push = signed_dv[p]
        out[2, p] = speed[p] - push * ((t > 0) * one - (t < 0) * one)
        # The true barrier ranks the intruders (the most critical one moves the own block).
        vx = own[p] * ci[p] - speed[p] * cj[p]
        vy = own[p] * si[p] - speed[p] * sj[p]
        out[3, p] = ((a * a + b * b) - d_safe_sq) + alpha[p] * (a * vx + b * vy)
        u = rx * ci[p] + ry * si[p]
        out[4, p] = own[p] + push * ((u > 0) * one - (u < 0) * one)
        w = direction * (sx * ci[p] + sy * si[p])
        out[5, p] = goal[p] - dp[p] * ((w > 0) * one - (w < 0) * one)


def _adversarial_rates(group, two_dp, signed_dv, dp, rate_mode,
                       coefficients):  # pragma: no cover - compiled by numba
    _expand(two_dp, rate_mode, group, coefficients[0])
    _expand(signed_dv, rate_mode, group, coefficients[1])
    _expand(dp, rate_mode, group, coefficients[2])


def _stream_bases(keys, salted, salt, steps, out):  # pragma: no cover - compiled by numba
    """``hash(hash(key, salt), step)`` per row (``hash(key, step)`` without ``salted``), as
    :func:`uas_sep_env.rng.combine` hashes (uint64 words, wrapping; ``salt`` and ``steps`` as
    the int64 counters' bits)."""
    golden = np.uint64(0x9E3779B97F4A7C15)
    one = np.uint64(1)
    mixed_salt = _mix64(salt * golden + one)
    for b in range(keys.shape[0]):
        h = _mix64(keys[b] ^ mixed_salt) if salted else keys[b]
        out[b] = _mix64(h ^ _mix64(steps[b] * golden + one))


def _contamination_rates(row, group, base, num_aircraft, bits, scale, rate, rate_mode, kappa_pos,
                         kappa_speed, direction, one, coefficients):  # pragma: no cover - numba
    """Per pair: its row's R-contamination coefficients
    (:func:`uas_sep_env.simulator.draw_kernel.contamination_rate`, the draw the sensing pass makes)."""
    for p in range(row.shape[0]):
        g = group[p]
        threshold = rate[0] if rate_mode == 0 else rate[g]
        two_dp, signed_dv, dp = _contamination_rate(base[g], row[p] - g * num_aircraft, bits, scale, threshold,
                                                    kappa_pos, kappa_speed, direction, one)
        coefficients[0, p] = two_dp
        coefficients[1, p] = signed_dv
        coefficients[2, p] = dp


def _adversarial_pairs(flat, width, row, slot, group, columns, values, ci, si, cj, sj, alpha,
                       alpha_mode, show_zero, direction, one, d_safe_sq, coefficients, out, marked,
                       best):  # pragma: no cover - compiled by numba
    """The adversarial rows from the gathered pairs and the rate coefficients already in
    ``coefficients[:3]``."""
    _expand(alpha, alpha_mode, group, coefficients[3])
    _adversarial_arith(values, ci, si, cj, sj, coefficients[0], coefficients[1], coefficients[2],
                       coefficients[3], show_zero, direction, one, d_safe_sq, out)
    first_minima(row, out[3], marked, best)
    write_rows(flat, width, row, slot, columns, out, marked, out[4], out[5], True)


# ----------------------------------------------------------------------------- uniform model
def _uniform_draws(row, slot, group, active, num_aircraft, base, bits, scale, own_draws,
                   pair_draws):  # pragma: no cover - compiled by numba
    """``2u - 1`` for 4 draws per flying row and 3 per pair, as
    :func:`~uas_sep_env.filters.degradation.row_uniforms` / ``pair_uniforms`` draw them
    (:func:`uas_sep_env.simulator.draw_kernel.uniform_draw`, exact in the dtype the arrays hold)."""
    for r in range(active.shape[0]):
        if active[r]:
            g = r // num_aircraft
            code = np.uint64(r - g * num_aircraft) * np.uint64(4)
            for d in range(4):
                own_draws[d, r] = _uniform_draw_one(base[g], code + np.uint64(d + 1), bits, scale)
        else:
            for d in range(4):
                own_draws[d, r] = 0.0
    for p in range(row.shape[0]):
        g = group[p]
        code = np.uint64((row[p] - g * num_aircraft + 1) * 4096 + slot[p]) * np.uint64(3)
        for d in range(3):
            pair_draws[d, p] = _uniform_draw_one(base[g], code + np.uint64(d + 1), bits, scale)


def _uniform_apply(flat, width, row, slot, group, columns, active, num_aircraft, position,
                   speed, rate_mode, own_draws, pair_draws,
                   own_shift):  # pragma: no cover - compiled by numba
    own_size, intruder_size = columns[0], columns[1]
    c_east, c_north, c_speed = columns[2], columns[3], columns[4]
    c_own_speed, c_goal = columns[5], columns[6]
    rows = active.shape[0]
    for r in range(rows):
        gi = 0 if rate_mode == 0 else r // num_aircraft
        own_shift[0, r] = own_draws[0, r] * position[gi]
        own_shift[1, r] = own_draws[1, r] * position[gi]
    for p in range(row.shape[0]):
        r = row[p]
        gi = 0 if rate_mode == 0 else group[p]
        base = r * width + own_size + slot[p] * intruder_size
        # r = p_i - p_j: the own error enters with +, the intruder's with -.
        rx = (-flat[base + c_east] + own_shift[0, r]) - pair_draws[0, p] * position[gi]
        ry = (-flat[base + c_north] + own_shift[1, r]) - pair_draws[1, p] * position[gi]
        flat[base + c_east] = -rx
        flat[base + c_north] = -ry
        flat[base + c_speed] = flat[base + c_speed] + pair_draws[2, p] * speed[gi]
    for r in range(rows):
        if active[r]:
            gi = 0 if rate_mode == 0 else r // num_aircraft
            own = r * width
            flat[own + c_own_speed] = flat[own + c_own_speed] + own_draws[2, r] * speed[gi]
            flat[own + c_goal] = flat[own + c_goal] + own_draws[3, r] * position[gi]


# ----------------------------------------------------------------------------- worst case
def _paper_worst_case_pairs(flat, width, row, slot, group, columns, values, ci, si, cj, sj, half,
                            dv, rate_mode, alpha, alpha_mode, one, d_safe_sq, write, row_speed,
                            coefficients, out, own_row, alpha_p, marked,
                            best):  # pragma: no cover - compiled by numba
    _expand(half, rate_mode, group, coefficients[0])
    _expand(dv, rate_mode, group, coefficients[1])
    _expand(alpha, alpha_mode, group, alpha_p)
    paper_worst_case(row, values, ci, si, cj, sj, coefficients[0], coefficients[1], alpha_p, one, d_safe_sq,
                     row_speed, out, own_row, marked, best)
    if write:
        write_rows(flat, width, row, slot, columns, out, marked, own_row, own_row, False)


# ----------------------------------------------------------------------------- CBF
def _cbf_slack_pairs(row, group, ci, si, cj, sj, out, own_row, alpha_p, step, lead, cross, curve,
                     alpha_mode, decay, decay_mode, law, d_safe_sq, worst, min_barrier,
                     coefficients, slack):  # pragma: no cover - compiled by numba
    _expand(lead, alpha_mode, group, coefficients[0])
    _expand(cross, alpha_mode, group, coefficients[1])
    _expand(curve, alpha_mode, group, coefficients[2])
    _expand(decay, decay_mode, group, coefficients[3])
    cbf_slack(row, ci, si, cj, sj, out, own_row, alpha_p, step, coefficients, law, d_safe_sq, worst,
              min_barrier, slack)


# ----------------------------------------------------------------------------- validation
def _rows_are_clean(flat, width, own_size, intruder_size, valid_column):  # pragma: no cover
    """Every entry finite and every validity flag exactly 0 or 1 (one pass)."""
    k = (width - own_size) // intruder_size
    for r in range(flat.shape[0] // width):
        base = r * width
        for c in range(width):
            value = flat[base + c]
            if value - value != 0:  # NaN or +-inf
                return False
        for slot in range(k):
            flag = flat[base + own_size + slot * intruder_size + valid_column]
            if flag != 0 and flag != 1:
                return False
    return True


# ----------------------------------------------------------------------------- action choice
def _maximum(a, b):  # pragma: no cover - compiled by numba
    """torch.maximum: NaN if either is NaN."""
    if a != a or b != b:
        return a + b
    return a if a > b else b


def _pick(code, m0, m1, m2):  # pragma: no cover - compiled by numba
    return m0 if code == 0 else (m1 if code == 1 else m2)


def _choose(s0, s1, s2, nom, least_violating):  # pragma: no cover - compiled by numba
    """The filtered code of one active aircraft from its worst slack per code and the
    policy's code ``nom`` (rule of :func:`~uas_sep_env.filters.cbf.select_action`), and
    whether any code is certified."""
    safe0, safe1, safe2 = s0 >= 0, s1 >= 0, s2 >= 0
    feasible = safe0 or safe1 or safe2
    m0, m1, m2 = safe0, safe1, safe2
    if least_violating and not feasible:
        best = _maximum(_maximum(s0, s1), s2)
        m0, m1, m2 = s0 == best, s1 == best, s2 == best
    side = 2 if s2 > s0 else 0
    second = side if nom == 1 else 1
    third = 2 if nom == 0 else (0 if nom == 2 else 2 - side)
    if _pick(nom, m0, m1, m2):
        return nom, feasible
    if _pick(second, m0, m1, m2):
        return second, feasible
    if _pick(third, m0, m1, m2):
        return third, feasible
    return nom, feasible


def _decide_actions(slack, nominal, active, least_violating, action, overridden,
                    infeasible):  # pragma: no cover - compiled by numba
    """Each aircraft's filtered code (:func:`_choose`; inactive ones keep theirs, never
    infeasible), whether an active aircraft's code changed, and whether none was certified."""
    for r in range(nominal.shape[0]):
        nom = nominal[r]
        action[r] = nom
        overridden[r] = False
        infeasible[r] = False
        # Only an active aircraft whose code is not certified needs the rule: one branch,
        # rarely taken (a branch on the activity pattern itself would mispredict often).
        valid = (nom >= 0) & (nom <= 2)
        certified = slack[r, nom if valid else 0] >= 0
        if not (active[r] & ~(valid & certified)):
            continue
        chosen, feasible = _choose(slack[r, 0], slack[r, 1], slack[r, 2], nom, least_violating)
        action[r] = chosen
        overridden[r] = chosen != nom
        infeasible[r] = not feasible


if AVAILABLE:
    _jit = numba.njit(cache=True, nogil=True, boundscheck=False)
    _inline = numba.njit(cache=True, nogil=True, inline="always")
    _maximum, _pick, _choose = _inline(_maximum), _inline(_pick), _inline(_choose)
    _expand = _jit(_expand)
    _adversarial_arith = _jit(_adversarial_arith)
    _gather_compiled = _jit(_gather)
    _rates, _contamination = _jit(_adversarial_rates), _jit(_contamination_rates)
    _bases = _jit(_stream_bases)
    _uniform_draw, _uniform = _jit(_uniform_draws), _jit(_uniform_apply)
    _adversarial = _jit(_adversarial_pairs)
    _paper = _jit(_paper_worst_case_pairs)
    _slack = _jit(_cbf_slack_pairs)
    _decide = _jit(_decide_actions)
    _clean = _jit(_rows_are_clean)
else:  # pragma: no cover
    _gather_compiled = _rates = _contamination = _adversarial = _paper = _slack = _decide = _bases = None
    _uniform_draw = _uniform = None
    _clean = None


def _require() -> None:
    if _adversarial is None:
        raise RuntimeError("the fused pair kernels need numba (pip install numba)")


# ----------------------------------------------------------------------------- entry points
Scratch = Callable[[str, tuple[int, ...], Any], np.ndarray]
"""``scratch(name, shape, dtype)``: a reusable work array of that shape (contents undefined);
the arrays never leave the call, so the caller may hand out the same memory every time
(fresh multi-kilobyte arrays would fault their pages on each call)."""


def gather_pairs(flat: np.ndarray, width: int, row: np.ndarray, slot: np.ndarray,
                 columns: np.ndarray, scratch: Scratch) -> tuple[np.ndarray, np.ndarray]:
    """The pairs' columns out of flat rows ``(R * width,)``.

    Args:
        row, slot: ``(Q,)`` int64 pairs sorted by ``(row, slot)``.
        columns: int64 positions named by :data:`COLUMNS`.
        scratch: Work arrays (:data:`Scratch`); the results are two of them.

    Returns:
        ``values (5, Q)``: ``r_east = p_i - p_j``, ``r_north``, ``v_j``, ``v_i``, distance to
        goal; ``headings (2, Q)``: ``psi_i``, ``psi_j``.
    """
    _require()
    q = row.shape[0]
    values = scratch("values", (5, q), flat.dtype)
    headings = scratch("headings", (2, q), flat.dtype)
    _gather_compiled(flat, width, row, slot, columns, values, headings)
    return values, headings


def adversarial_pairs(flat: np.ndarray, width: int, row: np.ndarray, slot: np.ndarray,
                      group: np.ndarray, columns: np.ndarray, values: np.ndarray,
                      directions: tuple[np.ndarray, ...],
                      rate: tuple[np.ndarray, np.ndarray, np.ndarray, int] | None,
                      alpha: tuple[np.ndarray, int], hide: bool, d_safe_sq: float,
                      scratch: Scratch, contamination: tuple | None = None) -> None:
    """Degrade the pairs of flat observation rows in place (the adversarial model, or the
    R-contamination model with ``contamination``).

    Args:
        flat: ``(R * width,)`` observation rows, written in place.
        group: ``(Q,)`` int64 batch row of each pair.
        values: ``(5, Q)`` of :func:`gather_pairs`.
        directions: ``(cos psi_i, sin psi_i, cos psi_j, sin psi_j)``, ``(Q,)`` each.
        rate: ``(2 d R kappa_p, d R kappa_v, R kappa_p, mode)`` (``d = +1`` hides, ``-1``
            shows danger), the three in one mode; ``None`` with ``contamination``.
        alpha: ``(alpha_s, mode)``.
        hide: ``adversary == "hide_danger"``.
        d_safe_sq: ``D_safe^2`` (m^2).
        scratch: Work arrays.
        contamination: ``(base (B,) int64 stream bases, N, (R values, mode), kappa_p,
            kappa_v)``: each row is fully degraded with probability ``R``.
    """
    _require()
    dtype = flat.dtype.type
    one = dtype(1.0)
    direction = one if hide else -one
    q = row.shape[0]
    coefficients = scratch("coefficients", (4, q), flat.dtype)
    if contamination is None:
        assert rate is not None
        _rates(group, *rate, coefficients)
    else:
        base, num_aircraft, (threshold, mode), kappa_pos, kappa_speed = contamination
        bits = 53 if flat.dtype == np.float64 else 24
        _contamination(row, group, base.view(np.uint64), num_aircraft, bits, 2.0 ** -bits, threshold, mode,
                       dtype(kappa_pos), dtype(kappa_speed), direction, one, coefficients)
    _adversarial(flat, width, row, slot, group, columns, values, *directions, *alpha,
                 one if hide else one - one, direction, one, dtype(d_safe_sq), coefficients,
                 scratch("out", (6, q), flat.dtype), scratch("marked", (q,), np.bool_),
                 scratch("best", (flat.shape[0] // width,), np.int64))


def stream_bases(keys: np.ndarray, salt: int | None, steps: np.ndarray) -> np.ndarray:
    """``(R,)`` int64 ``hash(hash(key, salt), step)`` (:func:`uas_sep_env.rng.combine`; with
    ``salt=None`` ``hash(key, step)``) of ``(R,)`` int64 keys and steps, in one compiled pass
    (the torch function spends ~12 small operators per level)."""
    _require()
    out = np.empty(keys.shape[0], np.uint64)
    salt_word = np.uint64(0 if salt is None else salt % 2**64)
    _bases(np.ascontiguousarray(keys, np.int64).view(np.uint64), salt is not None, salt_word,
           np.ascontiguousarray(steps, np.int64).view(np.uint64), out)
    return out.view(np.int64)


def uniform_pairs(flat: np.ndarray, width: int, row: np.ndarray, slot: np.ndarray,
                  group: np.ndarray, columns: np.ndarray, active: np.ndarray, num_aircraft: int,
                  base: np.ndarray, position: tuple[np.ndarray, int], speed: tuple[np.ndarray, int],
                  scratch: Scratch) -> None:
    """The uniform (benign) model written into flat rows in place.

    Args:
        active: ``(R,)`` bool rows of flying aircraft (own errors only there).
        base: ``(B,)`` int64 stream bases ``hash(key, step)``.
        position, speed: ``(R kappa_p, mode)`` and ``(R kappa_v, mode)`` (one mode).
        Others as for :func:`adversarial_pairs`.
    """
    _require()
    rows, q = active.shape[0], row.shape[0]
    bits = 53 if flat.dtype == np.float64 else 24
    own_draws = scratch("own_draws", (4, rows), flat.dtype)
    pair_draws = scratch("pair_draws", (3, q), flat.dtype)
    _uniform_draw(row, slot, group, active, num_aircraft, base.view(np.uint64), bits, 2.0 ** -bits,
                  own_draws, pair_draws)
    _uniform(flat, width, row, slot, group, columns, active, num_aircraft, position[0], speed[0],
             position[1], own_draws, pair_draws, scratch("own_shift", (2, rows), flat.dtype))


def paper_worst_case_pairs(flat: np.ndarray, width: int, row: np.ndarray, slot: np.ndarray,
                           group: np.ndarray, columns: np.ndarray, values: np.ndarray,
                           directions: tuple[np.ndarray, ...],
                           rate: tuple[np.ndarray, np.ndarray, int], alpha: tuple[np.ndarray, int],
                           d_safe_sq: float, write: bool, row_speed: np.ndarray,
                           scratch: Scratch) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The paper's worst-case state of the pairs (exact headings), optionally written into
    ``flat`` in place (``o*``).

    Args:
        rate: ``(2 R kappa_p, R kappa_v, mode)``: the ``r`` box half-width and the speed bound.
        row_speed: ``(R,)`` work array: the rows' own speeds (from ``values``), ``v*_i`` after
            (rows with pairs only).
        Others as for :func:`adversarial_pairs`.

    Returns:
        Work arrays ``out (6, Q)``: ``r*_east``, ``r*_north``, ``v*_j``, the pair's own
        ``v_i``, the pair's own barrier and ``h_k(s*)`` at the assembled state;
        ``own_row (Q,)``, each pair's ``v*_i``; ``alpha (Q,)``.
    """
    _require()
    q = row.shape[0]
    dtype = flat.dtype
    out, own_row, alpha_p = scratch("out", (6, q), dtype), scratch("own_row", (q,), dtype), \
        scratch("alpha", (q,), dtype)
    _paper(flat, width, row, slot, group, columns, values, *directions, *rate, *alpha,
           dtype.type(1.0), dtype.type(d_safe_sq), write, row_speed,
           scratch("coefficients", (2, q), dtype), out, own_row, alpha_p, scratch("marked", (q,), np.bool_),
           scratch("best", (row_speed.shape[0],), np.int64))
    return out, own_row, alpha_p


def cbf_slack_pairs(row: np.ndarray, group: np.ndarray, directions: tuple[np.ndarray, ...],
                    state: tuple[np.ndarray, np.ndarray, np.ndarray], step: float,
                    alpha: tuple[np.ndarray, np.ndarray, np.ndarray, int],
                    decay: tuple[np.ndarray, int], law: np.ndarray, d_safe_sq: float,
                    worst: np.ndarray, least: np.ndarray, scratch: Scratch) -> None:
    """Worst slack per row and action code and the least barrier per row.

    Args:
        state: ``(out, own_row, alpha)`` of :func:`paper_worst_case_pairs`.
        step: Prediction horizon (s).
        alpha: ``(2 dt + alpha, alpha dt, dt^2 + alpha dt, mode)``.
        decay: ``(1 - gamma, mode)``.
        law: ``(-2.57, 0, 2.57, 7.5, 36)``: the speed change of each action code and the speed
            envelope (m/s) in the dtype.
        worst: ``(R, 3)`` filled with ``+inf``, lowered in place to each row's worst slack.
        least: ``(R,)`` filled with ``+inf``, lowered in place to each row's least barrier.
    """
    _require()
    out, own_row, alpha_p = state
    dtype = own_row.dtype
    q = row.shape[0]
    _slack(row, group, *directions, out, own_row, alpha_p, dtype.type(step), *alpha, *decay, law,
           dtype.type(d_safe_sq), worst, least, scratch("coefficients", (4, q), dtype),
           scratch("slack", (3, q), dtype))


def decide_actions(slack: np.ndarray, nominal: np.ndarray, active: np.ndarray, least_violating: bool,
                   action: np.ndarray, overridden: np.ndarray, infeasible: np.ndarray) -> None:
    """:func:`~uas_sep_env.filters.cbf.select_action`'s choice over flat rows, into ``action``
    ``(R,)`` int64, ``overridden`` and ``infeasible`` ``(R,)`` bool, in one pass.

    Args:
        slack: ``(R, 3)`` worst slack per code.
        nominal: ``(R,)`` int64 codes.
        active: ``(R,)`` bool.
        least_violating: The fallback (else ``"nominal"``).
    """
    _require()
    _decide(slack, nominal, active, least_violating, action, overridden, infeasible)


def rows_are_clean(flat: np.ndarray, width: int, own_size: int, intruder_size: int,
                   valid_column: int) -> bool:
    """Whether flat rows ``(R * width,)`` are all finite with validity flags exactly 0 or 1
    (the fast predicate of :func:`~uas_sep_env.filters.pairs.check_finite_rows`, which
    names the offending entry when this is false)."""
    _require()
    return bool(_clean(flat, width, own_size, intruder_size, valid_column))
