"""Schedule, route geometry, dynamics and reward: the pure pieces of the simulator."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from uas_sep_env.constants import MAX_SPEED_MPS, MIN_SPEED_MPS
from uas_sep_env.reward import SeparationReward, StepOutcome
from uas_sep_env.routes import flight_routes, position_and_heading
from uas_sep_env.scenario import Route, Scenario, default_scenario
from uas_sep_env.simulator.dynamics import action_to_speed_change, next_speed
from uas_sep_env.simulator.schedule import sample_spawn_times


@given(seed=st.integers(0, 2**31 - 1))
@settings(max_examples=30, deadline=None)
def test_spawn_schedule_keeps_in_trail_gap(seed: int) -> None:
    s = default_scenario()
    table = flight_routes(s)
    times = sample_spawn_times(table.route_index, s.spawn_window_s, s.spawn_gap_s,
                               torch.Generator().manual_seed(seed))
    assert times.min() == 0 and times.max() <= s.spawn_window_s
    assert torch.equal(times, times.floor())
    for r in range(len(s.routes)):
        t = times[table.route_index == r]
        assert (t.diff() >= s.spawn_gap_s).all()


def test_spawn_schedule_is_deterministic_per_generator() -> None:
    idx = flight_routes(default_scenario()).route_index
    a = sample_spawn_times(idx, 900.0, 20, torch.Generator().manual_seed(5))
    b = sample_spawn_times(idx, 900.0, 20, torch.Generator().manual_seed(5))
    c = sample_spawn_times(idx, 900.0, 20, torch.Generator().manual_seed(6))
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_position_and_heading_along_a_dog_leg() -> None:
    # (0,0) -> (1000,0) -> (1000,1000): heading 0 on the first leg, pi/2 on the second.
    s = Scenario("s", (Route("r", ((0, 0), (1000, 0), (1000, 1000)), 1),), spawn_window_s=1.0)
    t = flight_routes(s)
    along = torch.tensor([[0.0, 400.0, 1000.0, 1500.0, 2000.0]]).T.expand(5, 1).contiguous()
    segments = t.segments.expand(5, 1, -1, -1).contiguous()
    pos, hdg = position_and_heading(segments, t.segment_end_m.expand(5, 1, -1).contiguous(), along)
    expected = torch.tensor([[0, 0], [400, 0], [1000, 0], [1000, 500], [1000, 1000]], dtype=torch.float32)
    assert torch.allclose(pos[:, 0], expected)
    assert torch.allclose(hdg[:, 0], torch.tensor([0, 0, 0, math.pi / 2, math.pi / 2]))
    assert float(t.length_m[0]) == 2000.0


@given(speed=st.floats(MIN_SPEED_MPS, MAX_SPEED_MPS), code=st.integers(0, 2))
def test_speed_stays_in_envelope(speed: float, code: int) -> None:
    change = action_to_speed_change(torch.tensor([code]))
    v = float(next_speed(torch.tensor([speed]), change)[0])
    assert MIN_SPEED_MPS <= v <= MAX_SPEED_MPS
    assert v == pytest.approx(min(max(speed + 2.57 * (code - 1), MIN_SPEED_MPS), MAX_SPEED_MPS), abs=1e-5)


def _outcome(d, change, acted, speed=None, started=None, arrived=None):  # type: ignore[no-untyped-def]
    z = torch.zeros_like(d, dtype=torch.bool)
    return StepOutcome(nearest_separation_m=d, speed_change=change, acted=acted,
                       speed_mps=torch.full_like(d, 20.0) if speed is None else speed,
                       nmac_started=z if started is None else started,
                       arrived=z if arrived is None else arrived)


def test_separation_reward_values() -> None:
    r = SeparationReward(nmac_penalty=1.0, conflict_radius_m=300.0, conflict_penalty=0.1,
                         speed_change_penalty=0.01)
    d = torch.tensor([[50.0, 100.0, 200.0, 300.0, float("inf"), 50.0]])
    change = torch.tensor([[0.0, 0.0, 1.0, -1.0, 0.0, 1.0]])
    acted = torch.tensor([[True, True, True, True, True, False]])
    out = r(_outcome(d, change, acted))
    # 100 m: ramp 1 -> -0.1; 200 m: ramp 0.5 -> -0.05, minus 0.01; 300 m: 0, minus 0.01.
    assert torch.allclose(out, torch.tensor([[-1.0, -0.1, -0.06, -0.01, 0.0, 0.0]]))


def test_optional_nmac_entry_and_off_cruise_terms() -> None:
    r = SeparationReward(conflict_penalty=0.0, speed_change_penalty=0.0, nmac_entry_penalty=5.0,
                         slow_flight_weight=0.2, fast_flight_weight=0.1)
    d = torch.tensor([[50.0, 50.0, 500.0, 500.0, 500.0, 500.0]])
    acted = torch.ones(1, 6, dtype=torch.bool)
    speed = torch.tensor([[20.0, 20.0, 10.0, 10.0, 30.0, 30.0]])
    started = torch.tensor([[True, False, False, False, False, False]])
    arrived = torch.tensor([[False, False, False, True, False, True]])
    out = r(_outcome(d, torch.zeros(1, 6), acted, speed, started, arrived))
    # entry: -1 - 5; inside only: -1; 10 m/s: -0.2 * 10/20 = -0.1; 30 m/s: -0.1 * 10/20 = -0.05;
    # arrived: no speed term.
    assert torch.allclose(out, torch.tensor([[-6.0, -1.0, -0.1, 0.0, -0.05, 0.0]]))


def test_reward_weights_are_validated() -> None:
    for name in ("nmac_entry_penalty", "slow_flight_weight", "fast_flight_weight"):
        with pytest.raises(ValueError, match=name):
            SeparationReward(**{name: -1.0})
        with pytest.raises(TypeError, match=name):
            SeparationReward(**{name: "1"})


def test_custom_reward_function_is_used_by_the_env() -> None:
    from uas_sep_env.simulator.core import BatchedAirspace

    calls = []

    def count_flying(outcome: StepOutcome) -> torch.Tensor:
        calls.append(outcome)
        return outcome.acted.to(torch.float32)

    sim = BatchedAirspace(default_scenario(), reward_fn=count_flying)
    sim.seed(0)
    sim.reset()
    result = sim.step(torch.ones(1, 65, dtype=torch.long))
    assert torch.equal(result.reward, result.acted.to(torch.float32))
    assert calls[0].speed_mps.shape == (1, 65)


@pytest.mark.parametrize("kwargs", [{"nmac_penalty": -1.0}, {"conflict_radius_m": 90.0},
                                    {"speed_change_penalty": float("nan")}])
def test_bad_reward_parameters(kwargs) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError):
        SeparationReward(**kwargs)
