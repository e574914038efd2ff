"""The per-aircraft observation: the ownship frame (hand-built geometries and invariants) and the
frozen scale."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from uas_sep_env.agent_observation import ObservationScale, agent_bounds, agent_rows, to_frame
from uas_sep_env.layout import ObservationLayout

LAYOUT = ObservationLayout(num_intruders=2)


def row(own_speed: float, own_heading: float, intruders: list[tuple[float, float, float, float]],
        dtype: type = np.float32) -> np.ndarray:
    """One row: own (speed, heading, 1000 m to go, hold), then (east, north, speed, heading) intruders."""
    out = np.zeros(LAYOUT.size, dtype=dtype)
    out[:4] = (own_speed, own_heading, 1000.0, 0.0)
    for k, (east, north, speed, heading) in enumerate(intruders):
        out[4 + 5 * k: 9 + 5 * k] = (east, north, speed, heading, 1.0)
    return out


def test_head_on_traffic_is_ahead_and_closing_whatever_the_route_direction() -> None:
    for heading in (0.0, 1.0, -2.5, math.pi):
        ahead = (400.0 * math.cos(heading), 400.0 * math.sin(heading))
        framed = to_frame(row(20.0, heading, [(*ahead, 15.0, heading + math.pi)]), LAYOUT, "ownship")
        along, cross, closing, lateral, valid = framed[4:9]
        assert along == pytest.approx(400.0, abs=1e-3) and cross == pytest.approx(0.0, abs=1e-3)
        assert closing == pytest.approx(-35.0, abs=1e-4) and lateral == pytest.approx(0.0, abs=1e-4)
        assert valid == 1.0


def test_crossing_from_the_left_and_overtaking() -> None:
    # own east at 20 m/s; an intruder 300 m north (left) flying south at 10 m/s
    crossing = to_frame(row(20.0, 0.0, [(0.0, 300.0, 10.0, -math.pi / 2)]), LAYOUT, "ownship")
    np.testing.assert_allclose(crossing[4:8], (0.0, 300.0, -20.0, -10.0), atol=1e-4)
    # an intruder 200 m behind, same heading, 25 m/s: behind (< 0) and gaining (+5 m/s)
    overtaking = to_frame(row(20.0, 0.7, [(-200.0 * math.cos(0.7), -200.0 * math.sin(0.7), 25.0, 0.7)]),
                          LAYOUT, "ownship")
    np.testing.assert_allclose(overtaking[4:8], (-200.0, 0.0, 5.0, 0.0), atol=1e-3)


def test_empty_slots_and_inactive_rows_stay_zero_and_the_world_frame_is_the_identity() -> None:
    one = row(20.0, 0.3, [(100.0, 50.0, 20.0, 0.0)])  # slot 1 empty
    framed = to_frame(one, LAYOUT, "ownship")
    assert not np.any(framed[9:]) and np.array_equal(framed[:4], one[:4])
    assert not np.any(to_frame(np.zeros(LAYOUT.size, np.float32), LAYOUT, "ownship"))
    assert to_frame(one, LAYOUT, "world") is one


angles = st.floats(-math.pi, math.pi)
speeds = st.floats(0.0, 36.0)
offsets = st.floats(-750.0, 750.0)


@settings(max_examples=200, deadline=None)
@given(speeds, angles, offsets, offsets, speeds, angles)
def test_the_rotation_keeps_distance_and_relative_speed(v, h, east, north, v_i, h_i) -> None:  # type: ignore[no-untyped-def]
    framed = to_frame(row(v, h, [(east, north, v_i, h_i)], np.float64), LAYOUT, "ownship")
    along, cross, rel_along, rel_cross = framed[4:8]
    assert math.hypot(along, cross) == pytest.approx(math.hypot(east, north), abs=1e-6)
    world_rel = (v_i * math.cos(h_i) - v * math.cos(h), v_i * math.sin(h_i) - v * math.sin(h))
    assert math.hypot(rel_along, rel_cross) == pytest.approx(math.hypot(*world_rel), abs=1e-6)


def test_numpy_and_torch_agree_and_batches_work() -> None:
    rng = np.random.default_rng(0)
    rows = np.stack([row(rng.uniform(0, 36), rng.uniform(-3, 3),
                         [(rng.uniform(-700, 700), rng.uniform(-700, 700), rng.uniform(0, 36),
                           rng.uniform(-3, 3))] * 2) for _ in range(12)]).reshape(3, 4, LAYOUT.size)
    scale = ObservationScale()
    for frame in ("world", "ownship"):
        ours = agent_rows(rows, LAYOUT, frame, scale)
        theirs = agent_rows(torch.as_tensor(rows), LAYOUT, frame, scale).numpy()
        np.testing.assert_allclose(ours, theirs, rtol=1e-6, atol=1e-6)
        low, high = agent_bounds(LAYOUT, frame, scale)
        assert np.all(ours >= low) and np.all(ours <= high)


def test_the_scale_is_fixed_and_round_trips() -> None:
    scale = ObservationScale()
    world = scale.vector(ObservationLayout(num_intruders=8, sensing_range_m=2000.0, position_margin_m=90.0))
    np.testing.assert_array_equal(world[:9], (36.0, np.float32(math.pi), 10_000.0, 1.0, 750.0, 750.0, 36.0,
                                              np.float32(math.pi), 1.0))
    assert scale.vector(LAYOUT, "ownship")[7] == 36.0  # the cross-track velocity column
    assert ObservationScale.from_dict(scale.to_dict()) == scale
    with pytest.raises(ValueError, match="keys"):
        ObservationScale.from_dict({"speed_mps": 1.0})
    with pytest.raises(ValueError, match="position_m"):
        ObservationScale(position_m=0.0)
    with pytest.raises(ValueError, match="frame"):
        scale.vector(LAYOUT, "body")
