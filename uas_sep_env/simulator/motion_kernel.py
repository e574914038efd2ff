"""The motion half of a simulator step fused into one CPU pass (numba).

:func:`advance_rows` does what :meth:`uas_sep_env.simulator.core.BatchedAirspace.step` does with ~60
torch operators before sensing: the speed law (:func:`uas_sep_env.simulator.dynamics.next_speed`),
the along-track move, arrivals (with the flight time interpolated inside the step), spawns
due by the new time, and the position and heading on the route polyline
(:func:`uas_sep_env.routes.position_and_heading`). It rounds exactly as those functions do
(every product in them is exact or a separate rounding; no fused multiply-add changes a
result), so the simulator's outputs are equal under both paths;
``tests/test_kernels.py`` checks whole batched episodes. The torch functions stay the
reference and run on other devices and where numba is missing.

Every state array it returns is freshly allocated (tensors the simulator handed out are never
written in place); only the ``(B,)`` clock and speed-change counter are updated in place, as
the torch path does.
"""

from __future__ import annotations

import functools

import numpy as np

from uas_sep_env.constants import CRUISE_SPEED_MPS, MAX_SPEED_MPS, MIN_SPEED_MPS, SPEED_STEP_MPS, STEP_S
from uas_sep_env.simulator.sensing_kernel import AVAILABLE, numba

__all__ = ["advance_rows"]


def _advance_rows(action_code, active, spawned, finished, speed, along, previous_action, flight_time,
                  spawn_time, time, speed_changes, route_length, segments, segment_end, time_limit,
                  step, speed_step, min_speed, max_speed, cruise, one):  # pragma: no cover - compiled
    rows, n = active.shape
    n_segments = segment_end.shape[2]
    dtype = speed.dtype
    zero = one - one
    minus_one = zero - one
    # Few output blocks (returning an array from a compiled function costs ~0.5 us), whose
    # planes the caller hands out as separate arrays.
    values = np.empty((8, rows, n), dtype)
    change, outcome_speed, new_speed, new_along = values[0], values[1], values[2], values[3]
    new_flight_time, new_previous, heading, to_goal = values[4], values[5], values[6], values[7]
    flags = np.empty((4, rows, n), np.bool_)
    arrived, new_active, new_spawned, new_finished = flags[0], flags[1], flags[2], flags[3]
    position = np.empty((rows, n, 2), dtype)
    ends = np.empty((2, rows), np.bool_)
    terminated, truncated = ends[0], ends[1]
    for r in range(rows):
        now = time[r] + step
        time[r] = now
        changes = 0
        all_finished = True
        for s in range(n):
            flying = active[r, s]
            code = action_code[r, s]
            command = zero
            if flying and code == 0:
                command = minus_one
            elif flying and code == 2:
                command = one
            if command != zero:
                changes += 1
            v = speed[r, s] + speed_step * command
            v = min(max(v, min_speed), max_speed)
            outcome_speed[r, s] = v
            flag = one if flying else zero
            a = along[r, s] + (step * v) * flag
            length = route_length[r, s]
            lands = flying and a >= length
            arrived[r, s] = lands
            if lands:
                overshoot = (a - length) / v
                new_flight_time[r, s] = (now - spawn_time[r, s]) - overshoot
            else:
                new_flight_time[r, s] = flight_time[r, s]
            still = flying and not lands
            done = finished[r, s] or lands
            new_finished[r, s] = done
            all_finished = all_finished and done
            change[r, s] = command
            previous = command
            spawns = spawn_time[r, s] <= now and not spawned[r, s]
            if spawns:
                a = zero
                v = cruise
                previous = zero
            new_spawned[r, s] = spawned[r, s] or spawns
            new_active[r, s] = still or spawns
            new_speed[r, s] = v
            new_along[r, s] = a
            new_previous[r, s] = previous
            # Position on the route polyline at min(along, length).
            at = min(a, length)
            to_goal[r, s] = length - at
            seg = 0
            while seg < n_segments and segment_end[r, s, seg] < at:
                seg += 1
            if seg > n_segments - 1:
                seg = n_segments - 1
            offset = at - segments[r, s, seg, 4]
            position[r, s, 0] = segments[r, s, seg, 0] + offset * segments[r, s, seg, 2]
            position[r, s, 1] = segments[r, s, seg, 1] + offset * segments[r, s, seg, 3]
            heading[r, s] = segments[r, s, seg, 5]
        speed_changes[r] += changes
        terminated[r] = all_finished
        truncated[r] = now >= time_limit[r] and not all_finished
    return values, flags, position, ends


@functools.cache
def _constants(dtype: np.dtype) -> tuple[np.generic, ...]:
    """Step, speed step, speed envelope, cruise speed and 1 in ``dtype``."""
    kind = dtype.type
    return tuple(kind(x) for x in (STEP_S, SPEED_STEP_MPS, MIN_SPEED_MPS, MAX_SPEED_MPS, CRUISE_SPEED_MPS, 1.0))


if AVAILABLE:
    _compiled = numba.njit(cache=True, nogil=True, boundscheck=False)(_advance_rows)
else:  # pragma: no cover
    _compiled = None


def advance_rows(action_code: np.ndarray, active: np.ndarray, spawned: np.ndarray, finished: np.ndarray,
                 speed: np.ndarray, along: np.ndarray, previous_action: np.ndarray, flight_time: np.ndarray,
                 spawn_time: np.ndarray, time: np.ndarray, speed_changes: np.ndarray,
                 route_length: np.ndarray, segments: np.ndarray, segment_end: np.ndarray,
                 time_limit: np.ndarray) -> tuple[np.ndarray, ...]:
    """Advance ``R`` rows of ``N`` flight slots by one step.

    Args:
        action_code: ``(R, N)`` int64 codes in {0, 1, 2} (ignored where not flying).
        active, spawned, finished: ``(R, N)`` bool flight states before the step.
        speed, along, previous_action, flight_time: ``(R, N)`` m/s, m, m/s, s.
        spawn_time: ``(R, N)`` scheduled spawn times (s).
        time: ``(R,)`` episode clock (s), advanced in place.
        speed_changes: ``(R,)`` int64 non-hold commands so far, incremented in place.
        route_length, segments, segment_end: the route tables (``(R, N)``, ``(R, N, S, 6)``,
            ``(R, N, S)``; :func:`uas_sep_env.routes.flight_routes`).
        time_limit: ``(R,)`` each row's time limit (s).

    Returns:
        New ``(change, outcome_speed, speed, along, arrived, active, spawned, finished,
        flight_time, previous_action, position (R, N, 2), heading)`` arrays, as the torch
        step leaves them; ``outcome_speed`` is the speed law's result before spawns reset
        the new flights to cruise (what the reward sees), ``speed`` the state after. Then
        ``to_goal`` ``(R, N)``, the distance left along the route (m, the own block's
        entry), and the ``(R,)`` bool ``terminated`` (every flight finished) and
        ``truncated`` (time limit reached first) flags.
    """
    if _compiled is None:
        raise RuntimeError("the fused motion kernel needs numba (pip install numba)")
    values, flags, position, ends = _compiled(
        action_code, active, spawned, finished, speed, along, previous_action, flight_time, spawn_time, time,
        speed_changes, route_length, segments, segment_end, time_limit, *_constants(speed.dtype))
    change, outcome_speed, new_speed, new_along, new_flight_time, new_previous, heading, to_goal = values
    arrived, new_active, new_spawned, new_finished = flags
    return (change, outcome_speed, new_speed, new_along, arrived, new_active, new_spawned, new_finished,
            new_flight_time, new_previous, position, heading, to_goal, ends[0], ends[1])
