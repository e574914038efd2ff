"""Per-aircraft GNSS errors as scalar compiled functions (numba), for the sensing pass.

The per-aircraft threat models (:mod:`uas_sep_env.stages.threats`: ``gauss_markov``,
``dropout``, ``spoofing``, ``heading``) give each aircraft ``j`` one error, the same in every
observer's view (:mod:`uas_sep_env.stages.threats._aircraft`): its position error ``e_j``
(m) and its shown velocity (speed m/s, heading rad). Their torch code is the reference; this
leaf module holds one scalar definition of each formula the sensing pass needs, in the
reference's order of operations and dtype:

* :class:`AircraftErrors`, the named record the sensing kernel writes the rows under
  (:func:`shifted`: ``rel_ij = rel~_ij + (e_j - e_i)`` per axis);
* the draws of :mod:`uas_sep_env.rng` (:func:`combined`, :func:`uniform53`,
  :func:`normal_uniforms`; the normals themselves are torch's
  :func:`~uas_sep_env.rng.box_muller_of` of those uniforms);
* each model's once-per-step state advance and its errors (:func:`gauss_markov_rows`,
  :func:`dropout_rows`, :func:`spoofing_rows`, :func:`heading_rows`), run before the pass
  writes the step's rows; a shown velocity that is not the truth's (:func:`keeps_velocity`
  says which round trips give the truth back exactly) is left in ``pending`` for the
  caller, which computes it here (:func:`show_flat`, :func:`shown_velocity`) for a few
  aircraft and with the reference's vectorised torch function for many.

The transcendental functions evaluated here are ``dropout``'s ``expm1`` (its loss
probability, compared with a draw), ``cos``/``sin`` (``v cos(psi)``) and the shown
velocity's ``cos``, ``sin``, ``hypot`` and ``atan2``, in float64 with the C library's, where
the reference has torch's; each is within one float64 ulp, so in float32 rows the two agree
except where a float64 value lies next to a float32 rounding boundary (about 2**-28 per
value), and then by one ulp. A leaf module (numpy and numba only).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from uas_sep_env.simulator.draw_kernel import mix64

try:  # numba is a dependency; without it the torch reference serves
    import numba
except ImportError:  # pragma: no cover - exercised only where numba is absent
    numba = None

__all__ = ["AVAILABLE", "AircraftErrors", "no_aircraft_errors", "shifted", "keeps_velocity", "shown_velocity",
           "show_flat", "combined", "uniform53", "normal_uniforms", "gauss_markov_uniforms", "gauss_markov_rows",
           "dropout_rows", "spoofing_rows", "wrapped", "heading_rows"]

AVAILABLE = numba is not None


class AircraftErrors(NamedTuple):
    """Per-aircraft errors of ``R`` batch rows of ``N`` flight slots, as the sensing pass
    applies them while it writes each pair (``N = 0``: none).

    Attributes:
        position_error_m: ``(R, N, 2)`` ``e`` (m, east/north): every observer ``i`` sees
            intruder ``j`` at ``rel~_ij + (e_j - e_i)``.
        speed_mps: ``(R, N)`` the speed each aircraft shows, in its own row and in every
            observer's slot for it (m/s).
        heading_rad: ``(R, N)`` the heading it shows (rad, in ``[-pi, pi]``).
        shifts_position: Apply ``position_error_m``.
        shows_velocity: Write ``speed_mps`` / ``heading_rad`` instead of the truth.
    """

    position_error_m: np.ndarray
    speed_mps: np.ndarray
    heading_rad: np.ndarray
    shifts_position: bool
    shows_velocity: bool


def no_aircraft_errors(dtype: np.dtype) -> AircraftErrors:
    """The record of a pass without per-aircraft errors (empty arrays of ``dtype``)."""
    return AircraftErrors(np.zeros((0, 0, 2), dtype), np.zeros((0, 0), dtype), np.zeros((0, 0), dtype), False, False)


_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_TWO_PI = 2.0 * math.pi
_UNIT53 = 2.0 ** -53


def shifted(rel, e_i, e_j):  # pragma: no cover - compiled by numba
    """``rel~ + (e_j - e_i)`` in the rows' dtype: the relative position observer ``i``
    shows for intruder ``j`` (as :func:`~uas_sep_env.stages.threats._aircraft.apply_aircraft_errors`)."""
    return rel + (e_j - e_i)


def combined(h, counter):  # pragma: no cover - compiled by numba
    """``hash(h, counter)`` (uint64; ``counter`` int64): one step of :func:`uas_sep_env.rng.combine`."""
    return mix64(h ^ mix64(np.uint64(counter) * _GOLDEN + np.uint64(1)))


def uniform53(h):  # pragma: no cover - compiled by numba
    """The float64 uniform in ``[0, 1)`` of hash ``h`` (53 top bits), as :func:`uas_sep_env.rng.uniform`."""
    return np.float64(h >> np.uint64(11)) * _UNIT53


def normal_uniforms(prefix, counter):  # pragma: no cover - compiled by numba
    """The two float64 uniforms ``rng.normal(key, ..., counter)`` turns into a normal (Box-Muller,
    :func:`uas_sep_env.rng.box_muller`), from the hash ``prefix`` of ``(key, ...)``: those of
    ``(..., counter, 0)`` and ``(..., counter, 1)``, as ``(-u1, 2 pi u2)`` (what
    :func:`uas_sep_env.rng.box_muller_of` takes: an exact negation, one rounded product)."""
    h = combined(prefix, counter)
    return -uniform53(combined(h, 0)), _TWO_PI * uniform53(combined(h, 1))


def gauss_markov_uniforms(restart, moving, step, episode_key, salt, prefix, uniforms):  # pragma: no cover - numba
    """The uniforms of ``GaussMarkovBias``'s draws this pass into ``uniforms`` ``(2, R, N,
    A)`` (as :func:`normal_uniforms` gives them): counter -1 (the stationary draw) for the
    rows of ``restart``, the step for the rows of ``moving`` (other rows are left as they
    are). ``prefix`` ``(R, N, A)`` uint64 keeps the hash of ``(episode key, salt, aircraft,
    axis)`` of each row's episode (written at its restart), so a step hashes only its own
    counters."""
    axes = uniforms.shape[3]
    for r in range(uniforms.shape[1]):
        if restart[r]:
            key = _row_key(episode_key[r], salt)
            for s in range(uniforms.shape[2]):
                prefix_s = combined(key, s)
                for a in range(axes):
                    prefix[r, s, a] = combined(prefix_s, a)
        elif not moving[r]:
            continue
        counter = -1 if restart[r] else step[r]
        for s in range(uniforms.shape[2]):
            for a in range(axes):
                uniforms[0, r, s, a], uniforms[1, r, s, a] = normal_uniforms(prefix[r, s, a], counter)


def norm2(x, y):  # pragma: no cover - compiled by numba
    """``torch.linalg.vector_norm`` of ``(x, y)`` as torch's CPU reduction computes it,
    ``sqrt(fma(y, y, x * x))``: exactly for float32 (the products are exact in float64, one
    rounding to float32 after the sum, as a fused multiply-add rounds); for float64 without
    the fusion (within an ulp)."""
    if type(x) is np.float32:
        xx = np.float64(np.float32(np.float64(x) * np.float64(x)))
        return np.float32(math.sqrt(np.float64(np.float32(np.float64(y) * np.float64(y) + xx))))
    return type(x)(math.sqrt(x * x + y * y))


def clipped(x, y, limit, tiny, number):  # pragma: no cover - compiled by numba
    """``(x, y)`` scaled down to a norm of at most ``limit``, as
    :func:`~uas_sep_env.stages.threats._aircraft.clip_norm` (float32); ``number``: the limit
    is a Python number there (torch divides a number by a tensor as ``reciprocal * number``)."""
    norm = norm2(x, y)
    if norm > limit:
        norm = norm if norm > tiny else tiny
        scale = (type(norm)(1) / norm) * limit if number else limit / norm
        return x * scale, y * scale
    return x, y


def keeps_velocity(speed, heading, u_east, u_north, single):  # pragma: no cover - compiled by numba
    """Whether adding the velocity error ``u`` gives the truth's speed and heading back,
    bit for bit, in the reference (``_aircraft.shown_velocity``: float64 trigonometry,
    rounded): with ``u = 0`` and float32 rows (``single``), whenever ``speed >= 1e-30`` and
    ``|heading| < pi``, as the float64 round trip is then within a few float64 ulps of the
    float32 inputs, far inside their float32 rounding intervals."""
    return single and u_east == 0 and u_north == 0 and speed >= 1e-30 and abs(np.float64(heading)) < math.pi


def _show(r, s, speed, heading, u_east, u_north, single, out, pending):  # pragma: no cover - compiled by numba
    """Aircraft ``(r, s)``'s shown velocity: the truth where :func:`keeps_velocity`, else its
    velocity error is left in ``pending`` (``(velocity error (R, N, 2), needs (R, N))``) for
    the reference's trigonometry (torch, after the call)."""
    out.speed_mps[r, s], out.heading_rad[r, s] = speed, heading
    if not keeps_velocity(speed, heading, u_east, u_north, single):
        pending[0][r, s, 0], pending[0][r, s, 1] = u_east, u_north
        pending[1][r, s] = True


def shown_velocity(speed, heading, u_east, u_north):  # pragma: no cover - compiled by numba
    """The speed and heading an aircraft shows with the velocity error ``u`` (m/s) added to its
    true velocity, as the ``velocity_error`` branch of
    :func:`~uas_sep_env.stages.threats._aircraft.shown_velocity`: float64 ``cos``, ``sin``,
    ``hypot`` and ``atan2`` (the C library's, where the reference has torch's; each within one
    float64 ulp of the exact value), rounded to the dtype, the heading clamped to ``[-pi, pi]``."""
    s, h = np.float64(speed), np.float64(heading)
    east = s * math.cos(h) + np.float64(u_east)
    north = s * math.sin(h) + np.float64(u_north)
    pi = type(speed)(math.pi)
    return type(speed)(math.hypot(east, north)), _clamp(type(speed)(math.atan2(north, east)), -pi, pi)


def show_flat(index, speed, heading, error, out_speed, out_heading):  # pragma: no cover - numba
    """:func:`shown_velocity` of the flat aircraft ``index`` (int64): ``speed``, ``heading``
    ``(B N,)``, ``error`` ``(B N, 2)`` (m/s), written into ``out_speed``, ``out_heading``."""
    for i in index:
        out_speed[i], out_heading[i] = shown_velocity(speed[i], heading[i], error[i, 0], error[i, 1])


def _clamp(x, low, high):  # pragma: no cover - compiled by numba
    """``torch.clamp`` (NaN stays NaN)."""
    x = low if x < low else x
    return high if x > high else x


def _row_key(episode_key, salt):  # pragma: no cover - compiled by numba
    """The stage's key of a row's episode: ``combine(episode key, salt)``."""
    return combined(np.uint64(episode_key), salt)


def gauss_markov_rows(state, noise, restart, moving, step, last_step, phi, gain, sigma, zone_factor, bound, limit,
                      number, truth, out, pending):  # pragma: no cover - compiled by numba
    """``GaussMarkovBias`` over ``R`` rows of ``N`` slots: restart the rows of ``restart``
    (``sigma w``), advance the rows of ``moving`` to ``step`` (``e <- phi e + sigma gain w``),
    then write the errors of every row into ``out`` (:class:`AircraftErrors`).

    Args:
        state: ``(R, N, 4)`` the process (position m, velocity m/s), in place.
        noise: ``(R, N, A)`` the draws ``w`` of this pass (:func:`gauss_markov_uniforms`); ``A
            = 2``: position only (velocity exact), 4: both.
        restart, moving: ``(R,)`` bool.
        step, last_step: ``(R,)`` int64 the pass's step and the state's (``last_step`` in place).
        phi, gain: ``(R,)`` ``exp(-dt / tau_s)`` and ``sqrt(1 - phi^2)`` of each row's step.
        sigma: ``(R, 4)`` ``R sigma`` per component; zone_factor: ``(R, N)`` ``1 + gain I(p)``
            (``(0, 0)``: no zones).
        bound, limit: ``(R,)`` ``R kappa_p`` (m) and ``R kappa_v`` (m/s); number: ``R`` is a
            number (not a tensor) in the reference (:func:`clipped`).
        truth: ``(speed, heading, active)`` ``(R, N)`` each; out: the record written (an
            aircraft not flying, whose shown velocity no row shows, gets the truth's, so the
            costly trigonometry is spent on flying aircraft only); pending: the velocity
            errors whose shown velocity the caller computes (:func:`_show`).
    """
    rows, n, axes = noise.shape
    tiny = state.dtype.type(1e-12)
    single = state.itemsize == 4  # float32 rows
    zoned = zone_factor.shape[0] > 0
    for r in range(rows):
        for s in range(n):
            if restart[r] or moving[r]:
                for a in range(axes):
                    scale = sigma[r, a] * zone_factor[r, s] if zoned else sigma[r, a]
                    if restart[r]:
                        state[r, s, a] = scale * noise[r, s, a]
                    else:
                        state[r, s, a] = phi[r] * state[r, s, a] + (scale * gain[r]) * noise[r, s, a]
            out.position_error_m[r, s, 0] = _clamp(state[r, s, 0], -bound[r], bound[r])
            out.position_error_m[r, s, 1] = _clamp(state[r, s, 1], -bound[r], bound[r])
            if axes > 2:
                if truth[2][r, s]:  # only a flying aircraft shows a velocity
                    u0, u1 = clipped(state[r, s, 2], state[r, s, 3], limit[r], tiny, number)
                    _show(r, s, truth[0][r, s], truth[1][r, s], u0, u1, single, out, pending)
                else:
                    out.speed_mps[r, s], out.heading_rad[r, s] = truth[0][r, s], truth[1][r, s]
        if restart[r] or moving[r]:
            last_step[r] = step[r]


def _truth_velocity(speed, heading):  # pragma: no cover - compiled by numba
    """``(speed cos(heading), speed sin(heading))``, float64 trigonometry rounded to the dtype."""
    h = np.float64(heading)
    return speed * type(speed)(math.cos(h)), speed * type(speed)(math.sin(h))


def _next_age(old, dt, loses, outage_s, zero):  # pragma: no cover - compiled by numba
    """An aircraft's age of fix (s) one advance of ``dt`` later (``Dropout._advance``):
    ``loses``: it flies with a fix and its draw fell below the loss probability."""
    new = old + dt if old > 0 else (dt if loses else zero * dt)
    return zero * new if new > outage_s else new


def dropout_rows(fix, age, restart, moving, step, last_step, episode_key, salt, zones, coefficients, dead_reckon,
                 bound, limit, number, truth, out, pending):  # pragma: no cover - compiled by numba
    """``Dropout`` over ``R`` rows of ``N`` slots: restart the rows of ``restart`` (a fix now),
    advance the rows of ``moving`` to ``step`` (fix losses with probability ``1 -
    exp(-lambda dt)``, outages of ``outage_s``), then write every row's errors into ``out``.

    Args:
        fix: ``(R, N, 6)`` the last fix: position (m, 2), velocity (m/s, 2; valid during an
            outage), speed (m/s) and heading (rad) of the truth then, in place.
        age: ``(R, N)`` seconds since the last fix, in place.
        restart, moving, step, last_step, episode_key, salt: As :func:`gauss_markov_rows`.
        zones: ``(R, N)`` zone intensity at the true positions (``(0, 0)``: no zones).
        coefficients: ``(rate_per_s, zone_rate_per_s, outage_s)`` (1/s, 1/s, s) in the dtype.
        dead_reckon: The estimate is ``p(t_f) + v(t_f) age`` (else the last fix).
        bound, limit, number: As :func:`gauss_markov_rows`.
        truth: ``(position (R, N, 2), speed, heading, active)``; out, pending: As
            :func:`gauss_markov_rows`.
    """
    position, speed, heading, active = truth
    rows, n = age.shape
    zero = age.dtype.type(0)
    tiny = age.dtype.type(1e-12)
    single = age.itemsize == 4  # float32 rows
    background, zone_rate, length = coefficients
    zoned = zones.shape[0] > 0
    for r in range(rows):
        key = _row_key(episode_key[r], salt)
        dt = age.dtype.type(step[r] - last_step[r])
        threshold = -math.expm1(-np.float64(background * dt))  # without zones, the row's
        for s in range(n):
            fresh = restart[r]
            if moving[r] and not fresh:
                old = age[r, s]
                loses = False
                if old == 0 and active[r, s]:  # only a flying aircraft with a fix draws
                    if zoned:
                        threshold = -math.expm1(-np.float64((background + zone_rate * zones[r, s]) * dt))
                    u = age.dtype.type(uniform53(combined(combined(key, s), step[r])))
                    loses = np.float64(u) < threshold
                new = _next_age(old, dt, loses, length, zero)
                fresh = new == 0
                if not fresh and old == 0:  # the outage starts: the fix is the previous second's truth
                    fix[r, s, 2], fix[r, s, 3] = _truth_velocity(fix[r, s, 4], fix[r, s, 5])
                age[r, s] = new
            if fresh:
                fix[r, s, 0], fix[r, s, 1] = position[r, s, 0], position[r, s, 1]
                fix[r, s, 4], fix[r, s, 5] = speed[r, s], heading[r, s]
                age[r, s] = zero
            if not active[r, s]:  # not observed: the pass reads the errors of flying aircraft only
                continue
            out.position_error_m[r, s, 0] = zero * position[r, s, 0]
            out.position_error_m[r, s, 1] = zero * position[r, s, 1]
            if age[r, s] > 0:
                _dropout_errors(r, s, fix, age, position, speed, heading, dead_reckon, bound[r], limit[r], number,
                                tiny, single, out, pending)
            elif keeps_velocity(speed[r, s], heading[r, s], zero, zero, single):  # a fix: no velocity error
                out.speed_mps[r, s], out.heading_rad[r, s] = speed[r, s], heading[r, s]
            else:  # the reference's error 0 v keeps v's signs
                ve, vn = _truth_velocity(speed[r, s], heading[r, s])
                _show(r, s, speed[r, s], heading[r, s], zero * ve, zero * vn, single, out, pending)
        if restart[r] or moving[r]:
            last_step[r] = step[r]


def _dropout_errors(r, s, fix, age, position, speed, heading, dead_reckon, bound, limit, number, tiny, single,
                    out, pending):  # pragma: no cover - compiled by numba
    """The errors of an aircraft without a fix (``Dropout.errors``)."""
    east, north = fix[r, s, 0], fix[r, s, 1]
    if dead_reckon:
        east = east + fix[r, s, 2] * age[r, s]
        north = north + fix[r, s, 3] * age[r, s]
    out.position_error_m[r, s, 0] = _clamp(east - position[r, s, 0], -bound, bound)
    out.position_error_m[r, s, 1] = _clamp(north - position[r, s, 1], -bound, bound)
    ve, vn = _truth_velocity(speed[r, s], heading[r, s])
    u0, u1 = clipped(fix[r, s, 2] - ve, fix[r, s, 3] - vn, limit, tiny, number)
    _show(r, s, speed[r, s], heading[r, s], u0, u1, single, out, pending)


def spoofing_rows(spoofed, direction, walked, walking, moving, restart, step, last_step, coefficients, reach,
                  spoof_velocity, active, truth, out, pending):  # pragma: no cover - compiled by numba
    """``Spoofing`` over ``R`` rows of ``N`` slots, after the rows of ``restart`` restarted
    (the reference's draws, in torch): advance the rows of ``moving`` to ``step`` (each spoofed
    flying aircraft past the onset walks ``rate dt``, up to ``reach``), then write every
    row's errors into ``out`` (``e = walked d``, ``u = rate d`` while walking).

    Args:
        spoofed, walking: ``(R, N)`` bool; direction: ``(R, N, 2)`` unit vectors; walked:
            ``(R, N)`` m; all in place.
        moving, restart, step, last_step: As :func:`gauss_markov_rows`.
        coefficients: ``(rate_mps, onset_s)`` in the dtype; reach: ``(R,)`` ``R kappa_p`` (m).
        spoof_velocity: Shift the velocity by the walk while it walks.
        active: ``(R, N)`` bool flying; truth: ``(speed, heading)``; out, pending: As
            :func:`gauss_markov_rows`.
    """
    rate, onset = coefficients
    zero = walked.dtype.type(0)
    single = walked.itemsize == 4  # float32 rows
    for r in range(walked.shape[0]):
        dt = walked.dtype.type(step[r] - last_step[r])
        go = moving[r] and not restart[r]
        after_onset = walked.dtype.type(step[r]) > onset
        for s in range(walked.shape[1]):
            if go:
                old = walked[r, s]
                new = old
                if after_onset and active[r, s] and spoofed[r, s]:
                    new = old + rate * dt
                    new = new if new < reach[r] or new != new else reach[r]
                walking[r, s] = new > old
                walked[r, s] = new
            if not active[r, s]:
                continue
            out.position_error_m[r, s, 0] = walked[r, s] * direction[r, s, 0]
            out.position_error_m[r, s, 1] = walked[r, s] * direction[r, s, 1]
            if spoof_velocity:
                speed = rate if walking[r, s] else zero
                _show(r, s, truth[0][r, s], truth[1][r, s], speed * direction[r, s, 0], speed * direction[r, s, 1],
                      single, out, pending)
        if restart[r] or moving[r]:
            last_step[r] = step[r]


def wrapped(angle):  # pragma: no cover - compiled by numba
    """``angle`` (float64, rad) wrapped to ``[-pi, pi)`` as ``_aircraft.wrap_angle`` (torch's
    ``remainder``: an exact ``fmod``, moved into the divisor's sign, then ``- pi``)."""
    x = angle + math.pi
    if 0 <= x < _TWO_PI:  # fmod(x, 2 pi) is x itself
        mod = x
    elif _TWO_PI <= x < 2 * _TWO_PI:  # fmod is x - 2 pi, exact there (Sterbenz)
        mod = x - _TWO_PI
    else:
        mod = np.fmod(x, _TWO_PI)
    if mod != 0 and mod < 0:
        mod += _TWO_PI
    return mod - math.pi


def heading_rows(bias, restart, moving, step, last_step, active, truth, out):  # pragma: no cover - numba
    """``HeadingError`` (``mode="bias"``) over ``R`` rows of ``N`` slots, after the rows of
    ``restart`` restarted (their draws, in torch): every flying aircraft shows its true speed
    and its heading turned by its bias ``(R, N)`` (rad), wrapped and clamped to ``[-pi, pi]``
    in the dtype; ``out`` as :func:`gauss_markov_rows`."""
    speed, heading = truth
    pi_d = bias.dtype.type(math.pi)
    for r in range(bias.shape[0]):
        for s in range(bias.shape[1]):
            if active[r, s]:
                shown = heading.dtype.type(wrapped(np.float64(heading[r, s]) + np.float64(bias[r, s])))
                shown = -pi_d if shown < -pi_d else shown
                out.heading_rad[r, s] = pi_d if shown > pi_d else shown
                out.speed_mps[r, s] = speed[r, s]
        if restart[r] or moving[r]:
            last_step[r] = step[r]


if numba is not None:
    _jit = numba.njit(cache=True, nogil=True, inline="always")
    shifted = _jit(shifted)
    combined = _jit(combined)
    uniform53 = _jit(uniform53)
    normal_uniforms = _jit(normal_uniforms)
    norm2 = _jit(norm2)
    clipped = _jit(clipped)
    keeps_velocity = _jit(keeps_velocity)
    _show = _jit(_show)
    shown_velocity = _jit(shown_velocity)
    show_flat = numba.njit(cache=True, nogil=True, boundscheck=False)(show_flat)
    _clamp = _jit(_clamp)
    _row_key = _jit(_row_key)
    _truth_velocity = _jit(_truth_velocity)
    _next_age = _jit(_next_age)
    _dropout_errors = _jit(_dropout_errors)
    gauss_markov_uniforms = numba.njit(cache=True, nogil=True, boundscheck=False)(gauss_markov_uniforms)
    gauss_markov_rows = numba.njit(cache=True, nogil=True, boundscheck=False)(gauss_markov_rows)
    dropout_rows = numba.njit(cache=True, nogil=True, boundscheck=False)(dropout_rows)
    spoofing_rows = numba.njit(cache=True, nogil=True, boundscheck=False)(spoofing_rows)
    wrapped = _jit(wrapped)
    heading_rows = numba.njit(cache=True, nogil=True, boundscheck=False)(heading_rows)
