"""The per-pair arithmetic of the paper's worst case and the CBF slack, compiled (numba), in
one place for both callers: the scalar functions of one pair (:func:`pair_worst_case`,
:func:`barrier_at`, :func:`pair_slack`, inlined) serve the post-hoc pair kernels
(:mod:`uas_sep_env.filters.pair_kernel`, through the array loops below over a call's ``Q``
gathered pairs) and the sensing pass's filters (:mod:`uas_sep_env.simulator.sensing_kernel`, over each
owner's kept pairs while the row is in cache).

The array loops take pairs as contiguous per-pair arrays and a ``row`` index per pair (the
owner's row, sorted), do branch-free arithmetic loops (which LLVM vectorises) in the rows'
dtype with every product and sum rounded on its own (no fused multiply-add), and propagate
NaN through segment minima as torch's ``scatter_reduce(amin)`` does, so both callers equal the
torch functions of :mod:`~uas_sep_env.filters.worst_case` and :mod:`~uas_sep_env.filters.cbf`
(``tests/filters/test_pair_kernel.py``, ``tests/stages/test_in_sensing_filters.py``).

A leaf module (numba only): numba's on-disk cache does not notice when a jitted function
called from another file changes, so these change only together with their callers.
"""

from __future__ import annotations

try:  # numba is a dependency; without it the torch functions serve (see pair_kernel)
    import numba
except ImportError:  # pragma: no cover - exercised only where numba is absent
    numba = None

AVAILABLE = numba is not None

__all__ = ["AVAILABLE", "clamp", "barrier_at", "pair_worst_case", "pair_slack", "first_minima", "write_rows",
           "paper_arith", "assembled_barrier", "paper_worst_case", "cbf_slack"]


def clamp(x, low, high):  # pragma: no cover - compiled by numba
    """torch.clamp as selects (NaN stays NaN), so the loop vectorises."""
    x = low if x < low else x
    return high if x > high else x


def barrier_at(rx, ry, speed, own, ci, si, cj, sj, alpha, d_safe_sq):  # pragma: no cover - numba
    """``h = |r|^2 - D^2 + alpha r . (v_i - v_j)`` (m^2) of one pair: ``r = p_i - p_j`` (m),
    intruder and own speed (m/s), both headings' cosines and sines."""
    vx = own * ci - speed * cj
    vy = own * si - speed * sj
    return ((rx * rx + ry * ry) - d_safe_sq) + alpha * (rx * vx + ry * vy)


def pair_worst_case(a, b, speed, own, ci, si, cj, sj, half, dv, alpha, one,
                    d_safe_sq):  # pragma: no cover - compiled by numba
    """One pair's own worst case in the paper's box (``half = 2 R kappa_p``, ``dv = R
    kappa_v``): ``(r*_east, r*_north, v*_j, v*_i, h)`` from the observed ``r = p_i - p_j``
    ``(a, b)`` and speeds."""
    rx = a - half * ((a > 0) * one - (a < 0) * one)
    ry = b - half * ((b > 0) * one - (b < 0) * one)
    t = rx * ci + ry * si
    u = rx * cj + ry * sj
    own_p = own - dv * ((t > 0) * one - (t < 0) * one)
    speed_p = speed + dv * ((u > 0) * one - (u < 0) * one)
    return rx, ry, speed_p, own_p, barrier_at(rx, ry, speed_p, own_p, ci, si, cj, sj, alpha, d_safe_sq)


def pair_slack(rx, ry, speed, own, ci, si, cj, sj, alpha, barrier, step, lead, cross, curve, decay, law,
               d_safe_sq):  # pragma: no cover - compiled by numba
    """The CBF slack ``h(f(s*, a)) - (1 - gamma) h(s*)`` of one pair for the three action
    codes, at the assembled worst case (``barrier``: ``h(s*)``); ``lead, cross, curve`` =
    ``2 dt + alpha, alpha dt, dt^2 + alpha dt``, ``decay = 1 - gamma``; ``law``: each code's
    speed change and the envelope (m/s)."""
    ux = own * ci - speed * cj
    uy = own * si - speed * sj
    ax = rx + step * ux
    ay = ry + step * uy
    a_q = ax * ci + ay * si
    c0 = (((ax * ax + ay * ay) - d_safe_sq) + alpha * (ax * ux + ay * uy)) - decay * barrier
    c1 = lead * a_q + cross * (ci * ux + si * uy)
    down = clamp(own + law[0], law[3], law[4]) - own
    hold = clamp(own + law[1], law[3], law[4]) - own
    up = clamp(own + law[2], law[3], law[4]) - own
    return c0 + down * (c1 + down * curve), c0 + hold * (c1 + hold * curve), c0 + up * (c1 + up * curve)


def first_minima(row, h, marked, best):  # pragma: no cover - compiled by numba
    """Mark in each row the first pair of the least ``h`` (ties to the lower slot), as
    :func:`~uas_sep_env.filters.pairs.segment_first_min`; a row with a NaN ``h`` gets no
    mark (torch's amin is NaN there). ``best``: ``(R,)`` int64 work array.

    Branch-free per pair (rows hold ~2 pairs, so a branch on the row's end mispredicts
    about every other pair)."""
    total = row.shape[0]
    best[:] = -1
    nan = False
    for p in range(total):
        r = row[p]
        b = best[r]
        value = h[p]
        nan = nan or value != value
        best[r] = p if (b < 0) or (value < h[b]) else b
    if nan:
        for p in range(total):
            if h[p] != h[p]:
                best[row[p]] = -2  # no pair of this row is marked
    for p in range(total):
        marked[p] = best[row[p]] == p


def write_rows(flat, width, row, slot, columns, slots, marked, own_speed, goal,
               with_goal):  # pragma: no cover - compiled by numba
    """Write the pairs' slots (relative position ``slots[0:2]`` as ``p_i -
    p_j``, intruder speed ``slots[2]``) and, for each row's marked pair, the own speed (and
    the distance to goal with ``with_goal``) in one sweep over the rows: pairs are sorted by
    row, so each row's cache lines are visited once (inside a step the rows are cold, and one
    pass per column would fetch them again)."""
    own_size, intruder_size = columns[0], columns[1]
    c_east, c_north, c_speed = columns[2], columns[3], columns[4]
    c_own_speed, c_goal = columns[5], columns[6]
    for p in range(row.shape[0]):
        own = row[p] * width
        base = own + own_size + slot[p] * intruder_size
        flat[base + c_east] = -slots[0, p]
        flat[base + c_north] = -slots[1, p]
        flat[base + c_speed] = slots[2, p]
        if marked[p]:
            flat[own + c_own_speed] = own_speed[p]
            if with_goal:
                flat[own + c_goal] = goal[p]


def paper_arith(values, ci, si, cj, sj, half, dv, alpha, one, d_safe_sq,
                out):  # pragma: no cover - compiled by numba
    """Each pair's worst case on its own: ``out[0:5]`` ``r*_east, r*_north, v*_j, v*_i`` and
    the pair's barrier."""
    for p in range(values.shape[1]):
        rx, ry, speed_p, own_p, barrier = pair_worst_case(values[0, p], values[1, p], values[2, p], values[3, p],
                                                          ci[p], si[p], cj[p], sj[p], half[p], dv[p], alpha[p], one,
                                                          d_safe_sq)
        out[0, p] = rx
        out[1, p] = ry
        out[2, p] = speed_p
        out[3, p] = own_p
        out[4, p] = barrier


def assembled_barrier(row, ci, si, cj, sj, alpha, row_speed, d_safe_sq, out,
                      own_row):  # pragma: no cover - compiled by numba
    """Each pair's barrier ``out[5]`` at its row's assembled state (own speed ``row_speed``)."""
    total = row.shape[0]
    for p in range(total):
        own_row[p] = row_speed[row[p]]
    for p in range(total):
        out[5, p] = barrier_at(out[0, p], out[1, p], out[2, p], own_row[p], ci[p], si[p], cj[p], sj[p], alpha[p],
                               d_safe_sq)


def paper_worst_case(row, values, ci, si, cj, sj, half, dv, alpha, one, d_safe_sq, row_speed, out, own_row,
                     marked, best):  # pragma: no cover - compiled by numba
    """The paper's worst-case state of the pairs (``values`` as
    ``pair_kernel.gather_pairs`` gives them; ``half`` ``2 R kappa_p``, ``dv`` ``R kappa_v``,
    ``alpha`` per pair) into ``out (6, Q)`` (``r*_east, r*_north, v*_j``, the pair's own
    ``v_i``, the pair's own barrier, the barrier at the assembled state), each row's ``v*_i``
    into ``row_speed`` and each pair's into ``own_row``; ``marked``: each row's critical pair."""
    total = row.shape[0]
    for p in range(total):  # the observed own speed of every row with pairs
        row_speed[row[p]] = values[3, p]
    paper_arith(values, ci, si, cj, sj, half, dv, alpha, one, d_safe_sq, out)
    # The own speed is the critical pair's (rows whose minimum is NaN keep the observed one).
    first_minima(row, out[4], marked, best)
    for p in range(total):
        if marked[p]:
            row_speed[row[p]] = out[3, p]
    # Every pair's barrier at that assembled state.
    assembled_barrier(row, ci, si, cj, sj, alpha, row_speed, d_safe_sq, out, own_row)


def cbf_slack(row, ci, si, cj, sj, out, own_row, alpha_p, step, coefficients, law, d_safe_sq, worst,
              min_barrier, slack):  # pragma: no cover - compiled by numba
    """Each row's worst slack per action code into ``worst (R, 3)`` and least barrier into
    ``min_barrier (R,)`` (both lowered in place) at the state of
    :func:`paper_worst_case` (``out``, ``own_row``, ``alpha_p``); ``coefficients (4, Q)``:
    ``2 dt + alpha``, ``alpha dt``, ``dt^2 + alpha dt``, ``1 - gamma`` per pair; ``law``:
    each code's speed change and the envelope (m/s); ``step``: dt (s); ``slack (3, Q)``:
    work array."""
    total = row.shape[0]
    for p in range(total):
        s0, s1, s2 = pair_slack(out[0, p], out[1, p], out[2, p], own_row[p], ci[p], si[p], cj[p], sj[p], alpha_p[p],
                                out[5, p], step, coefficients[0, p], coefficients[1, p], coefficients[2, p],
                                coefficients[3, p], law, d_safe_sq)
        slack[0, p] = s0
        slack[1, p] = s1
        slack[2, p] = s2
    # Segment minima as branch-free selects; a NaN anywhere takes the exact path that
    # propagates it as torch's amin does.
    nan = False
    for p in range(total):
        r = row[p]
        for code in range(3):
            value = slack[code, p]
            current = worst[r, code]
            nan = nan or value != value
            worst[r, code] = value if value < current else current
        value = out[5, p]
        nan = nan or value != value
        current = min_barrier[r]
        min_barrier[r] = value if value < current else current
    if nan:
        for p in range(total):
            r = row[p]
            for code in range(3):
                if slack[code, p] != slack[code, p]:
                    worst[r, code] = slack[code, p]
            if out[5, p] != out[5, p]:
                min_barrier[r] = out[5, p]


if AVAILABLE:
    _jit = numba.njit(cache=True, nogil=True, boundscheck=False)
    _inline = numba.njit(cache=True, nogil=True, inline="always")
    clamp, barrier_at = _inline(clamp), _inline(barrier_at)
    pair_worst_case, pair_slack = _inline(pair_worst_case), _inline(pair_slack)
    first_minima, write_rows = _jit(first_minima), _jit(write_rows)
    paper_arith, assembled_barrier = _jit(paper_arith), _jit(assembled_barrier)
    paper_worst_case, cbf_slack = _jit(paper_worst_case), _jit(cbf_slack)
