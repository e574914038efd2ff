"""The safety tracker's per-step update fused into one CPU pass (numba).

:func:`update_rows` folds one step's in-range pairs into the per-pair minimum separations and
finds the NMACs that began, as :meth:`uas_sep_env.simulator.safety.SafetyTracker.update` does with ~17
torch operators (scatter-min, membership of the pairs inside 100 m in last step's set, event
scatter). The results are equal (integer and min operations only); the torch method stays the
reference and runs on other devices, at resets and where numba is missing.
"""

from __future__ import annotations

import numpy as np

from uas_sep_env.constants import NMAC_DISTANCE_M
from uas_sep_env.simulator.sensing_kernel import AVAILABLE, numba

__all__ = ["update_rows"]


def _update_rows(row, own, intruder, separation_sq, inside_before, min_separation_sq, nmac_count,
                 nmac_per_aircraft, nmac_sq):  # pragma: no cover - compiled by numba
    batch, n, _ = min_separation_sq.shape
    flat = min_separation_sq.reshape(-1)
    q = row.shape[0]
    inside = np.empty(q, np.int64)
    began = np.empty(q, np.int64)
    p_inside = 0
    p_began = 0
    for k in range(q):
        i = own[k]
        j = intruder[k]
        sq = separation_sq[k]
        code = (row[k] * n + i) * n + j
        if sq < flat[code]:
            flat[code] = sq
        if sq < nmac_sq and i < j:
            inside[p_inside] = code
            p_inside += 1
            known = False
            for u in range(inside_before.shape[0]):
                if inside_before[u] == code:
                    known = True
                    break
            if not known:
                began[p_began] = code
                p_began += 1
    per_aircraft = np.zeros((batch, n), np.bool_)
    count = np.zeros((batch, n), np.int64)
    events = np.empty((p_began, 3), np.int64)
    for e in range(p_began):
        code = began[e]
        r = code // (n * n)
        i = (code // n) % n
        j = code % n
        events[e, 0] = r
        events[e, 1] = i
        events[e, 2] = j
        per_aircraft[r, i] = True
        per_aircraft[r, j] = True
        count[r, i] += 1
        count[r, j] += 1
        nmac_count[r] += 1
        nmac_per_aircraft[r, i] += 1
        nmac_per_aircraft[r, j] += 1
    return inside[:p_inside].copy(), events, per_aircraft, count


if AVAILABLE:
    _compiled = numba.njit(cache=True, nogil=True, boundscheck=False)(_update_rows)
else:  # pragma: no cover
    _compiled = None


def update_rows(row: np.ndarray, own: np.ndarray, intruder: np.ndarray, separation_sq: np.ndarray,
                inside_before: np.ndarray, min_separation_sq: np.ndarray, nmac_count: np.ndarray,
                nmac_per_aircraft: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Fold one step's in-range pairs of every row into the safety state.

    Args:
        row, own, intruder, separation_sq: ``(Q,)`` the in-range ordered pairs (batch row,
            slots, squared separation m^2) of :func:`uas_sep_env.simulator.sensing.in_range_pairs`.
        inside_before: ``(P,)`` int64 codes ``(row * N + i) * N + j`` (``i < j``) of the pairs
            inside the NMAC distance at the last step.
        min_separation_sq: ``(B, N, N)`` per-pair least squared separation, lowered in place.
        nmac_count: ``(B,)`` int64, incremented in place by the NMACs that began.
        nmac_per_aircraft: ``(B, N)`` int64, incremented in place.

    Returns:
        ``(inside codes (P',), began (E, 3) rows (row, i, j), per_aircraft (B, N) bool,
        count (B, N) int64)``, in the order :meth:`SafetyTracker.update` gives them.
    """
    if _compiled is None:
        raise RuntimeError("the fused safety kernel needs numba (pip install numba)")
    return _compiled(row, own, intruder, separation_sq, inside_before, min_separation_sq, nmac_count,
                     nmac_per_aircraft, separation_sq.dtype.type(NMAC_DISTANCE_M * NMAC_DISTANCE_M))
