"""The scalar formulas of ``uas_sep_env.simulator.aircraft_kernel`` equal their torch references bit for
bit (hypothesis): the draws' hashes and uniforms (``rng``), the norm and clip of a velocity
error (``_aircraft.clip_norm``), the wrapped heading (``_aircraft.wrap_angle``), and the
claim behind the skipped round trip (``keeps_velocity``: adding a zero velocity error gives a
float32 aircraft's speed and heading back through ``_aircraft.shown_velocity``); and the shown
velocity itself (``shown_velocity``: the C library's float64 trigonometry where the reference
has torch's), equal to the reference in float32 but for a one-ulp rounding at the rare value
next to a float32 rounding boundary."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from uas_sep_env.rng import combine, uniform
from uas_sep_env.simulator import aircraft_kernel as ak
from uas_sep_env.stages.threats._aircraft import clip_norm, shown_velocity, wrap_angle

pytestmark = pytest.mark.skipif(not ak.AVAILABLE, reason="numba is not installed")

numba = pytest.importorskip("numba")

FLOAT32 = st.floats(-1e4, 1e4, width=32, allow_subnormal=False)


@numba.njit(cache=False)
def _hash_uniform(key, counters):  # pragma: no cover - compiled by numba
    h = np.uint64(key)
    for c in counters:
        h = ak.combined(h, c)
    return h, ak.uniform53(h)


@numba.njit(cache=False)
def _clip_all(x, y, limit, number):  # pragma: no cover - compiled by numba
    out = np.empty((x.size, 2), x.dtype)
    for i in range(x.size):
        out[i, 0], out[i, 1] = ak.clipped(x[i], y[i], limit, x.dtype.type(1e-12), number)
    return out


@numba.njit(cache=False)
def _wrap_all(a):  # pragma: no cover - compiled by numba
    out = np.empty_like(a)
    for i in range(a.size):
        out[i] = ak.wrapped(a[i])
    return out


@numba.njit(cache=False)
def _keeps_all(speed, heading):  # pragma: no cover - compiled by numba
    out = np.empty(speed.size, np.bool_)
    for i in range(speed.size):
        out[i] = ak.keeps_velocity(speed[i], heading[i], speed.dtype.type(0), speed.dtype.type(0), True)
    return out


def _shown_all(speed: np.ndarray, heading: np.ndarray, error: np.ndarray) -> np.ndarray:
    """``(n, 2)`` speed and heading of ``aircraft_kernel.show_flat`` over every aircraft."""
    out = np.empty((speed.size, 2), speed.dtype)
    ak.show_flat(np.arange(speed.size), speed, heading, error, out[:, 0], out[:, 1])
    return out


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**62), st.lists(st.integers(-2, 2**40), min_size=1, max_size=5))
def test_hashes_and_uniforms_equal_rng(key: int, counters: list[int]) -> None:
    h, u = _hash_uniform(key, np.array(counters, np.int64))
    reference = combine(torch.tensor([key]), *counters)
    assert np.uint64(h).view(np.int64) == reference.item()
    assert u == uniform(torch.tensor([key]), *counters, dtype=torch.float64).item()


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(FLOAT32, FLOAT32), min_size=1, max_size=40), st.floats(0.5, 50.0, width=32),
       st.booleans())
def test_clipped_velocity_errors_equal_clip_norm(vectors: list[tuple[float, float]], limit: float,
                                                 number: bool) -> None:
    v = np.array(vectors, np.float32)
    reference = clip_norm(torch.from_numpy(v), limit if number else torch.tensor([limit], dtype=torch.float32))
    got = _clip_all(v[:, 0].copy(), v[:, 1].copy(), np.float32(limit), number)
    assert np.array_equal(got.view(np.uint32), reference.numpy().view(np.uint32))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-40.0, 40.0), min_size=1, max_size=50))
def test_wrapped_equals_wrap_angle(angles: list[float]) -> None:
    a = np.array(angles + [-math.pi, math.pi, 3 * math.pi, -3 * math.pi, 0.0, -0.0])
    reference = wrap_angle(torch.from_numpy(a)).numpy()
    assert np.array_equal(_wrap_all(a).view(np.int64), reference.view(np.int64))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(0.5, 300.0, width=32), st.floats(-3.0, 3.0, width=32)),
                min_size=1, max_size=60))
def test_a_zero_velocity_error_gives_the_truth_back_where_the_kernel_skips_it(
        aircraft: list[tuple[float, float]]) -> None:
    speed, heading = (np.array(x, np.float32) for x in zip(*aircraft, strict=True))
    below_pi = np.nextafter(np.float32(math.pi), np.float32(0))  # the float32 headings next to +-pi
    speed = np.append(speed, np.float32([12.0, 12.0, 12.0]))
    heading = np.append(heading, np.float32([below_pi, -below_pi, math.pi]))  # the last is > pi: it wraps
    shown_speed, shown_heading = shown_velocity(torch.from_numpy(speed), torch.from_numpy(heading),
                                                velocity_error=torch.zeros(speed.size, 2))
    keeps = _keeps_all(speed, heading)
    assert not keeps[-1]
    same = (shown_speed.numpy() == speed) & (shown_heading.numpy() == heading)
    assert same[keeps].all()


def _ulps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The distance of float32 arrays in units in the last place (same-sign values)."""
    return np.abs(a.view(np.int32).astype(np.int64) - b.view(np.int32).astype(np.int64))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 60.0, width=32), st.floats(-3.141590118408203, 3.141590118408203, width=32),
                          st.floats(-10.0, 10.0, width=32), st.floats(-10.0, 10.0, width=32)),
                min_size=1, max_size=60))
def test_the_shown_velocity_is_the_references_within_one_float32_ulp(
        aircraft: list[tuple[float, float, float, float]]) -> None:
    speed, heading, east, north = (np.array(x, np.float32) for x in zip(*aircraft, strict=True))
    error = np.stack([east, north], -1)
    shown_speed, shown_heading = shown_velocity(torch.from_numpy(speed), torch.from_numpy(heading),
                                                velocity_error=torch.from_numpy(error))
    kernel = _shown_all(speed, heading, error)
    assert (_ulps(kernel[:, 0], shown_speed.numpy()) <= 1).all()
    # atan2 of a vector on the negative east axis may be +-pi: compare the angles, then the bits
    same_sign = np.sign(kernel[:, 1]) == np.sign(shown_heading.numpy())
    assert (_ulps(kernel[same_sign, 1], shown_heading.numpy()[same_sign]) <= 1).all()
    assert np.allclose(np.abs(kernel[~same_sign, 1]), np.pi, atol=1e-6)
    assert (np.abs(kernel[:, 1]) <= np.float32(math.pi)).all()


def test_the_shown_velocity_equals_the_reference_bit_for_bit_on_a_large_sample() -> None:
    """On 200,000 random aircraft the kernel and the reference round to the same float32 value
    everywhere but at a rate of the order of 2**-28 (so at most a handful here)."""
    gen = np.random.default_rng(0)
    n = 200_000
    speed = gen.uniform(7.5, 36.0, n).astype(np.float32)
    heading = gen.uniform(-math.pi, math.pi, n).astype(np.float32)
    error = gen.uniform(-4.0, 4.0, (n, 2)).astype(np.float32)
    shown_speed, shown_heading = shown_velocity(torch.from_numpy(speed), torch.from_numpy(heading),
                                                velocity_error=torch.from_numpy(error))
    kernel = _shown_all(speed, heading, error)
    differ = (kernel[:, 0] != shown_speed.numpy()).sum() + (kernel[:, 1] != shown_heading.numpy()).sum()
    assert differ <= 3
