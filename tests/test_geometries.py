"""Hand-built encounters: NMAC counting (once per encounter) and minimum separation."""

from __future__ import annotations

import math

import pytest
import torch

from tests.conftest import simultaneous
from uas_sep_env.simulator.core import BatchedAirspace

HOLD, SLOW, FAST = 1, 0, 2


def fly(scenario, codes_for_step=None, steps=None):  # type: ignore[no-untyped-def]
    sim = BatchedAirspace(scenario, num_envs=1)
    sim.seed(0)
    sim.reset()
    n = scenario.n_flights
    t = 0
    events = []
    while True:
        codes = torch.full((1, n), HOLD) if codes_for_step is None else codes_for_step(t, sim)
        result = sim.step(codes)
        events.append(int(result.nmac.pairs.shape[0]))
        t += 1
        if bool(result.terminated[0] | result.truncated[0]) or (steps and t >= steps):
            return sim, events


def test_head_on_with_50m_offset_is_one_nmac_at_50m() -> None:
    # A flies east from x=-2000, B west from x=+2000 at y=50; both at 20 m/s from t=0.
    # Relative closing speed 40 m/s, so at t=100 both are at x=0: separation = 50 m exactly.
    sim, events = fly(simultaneous(((-2000, 0), (2000, 0)), ((2000, 50), (-2000, 50))))
    stats = sim.episode_stats()
    assert int(stats["nmac_count"][0]) == 1
    assert sum(events) == 1  # entered once, counted once though inside for several steps
    assert float(stats["mean_min_separation_m"][0]) == pytest.approx(50.0, abs=1e-3)


def test_crossing_through_the_same_point_is_one_nmac() -> None:
    # A: (-2000,0) -> (2000,0); B: (0,-2000) -> (0,2000); both reach the origin at t=100.
    sim, _ = fly(simultaneous(((-2000, 0), (2000, 0)), ((0, -2000), (0, 2000))))
    stats = sim.episode_stats()
    assert int(stats["nmac_count"][0]) == 1
    assert float(stats["mean_min_separation_m"][0]) == pytest.approx(0.0, abs=1e-3)


def test_offset_crossing_misses_at_141m() -> None:
    # B starts 200 m further south: d^2(t) = (20t - 2000)^2 + (20t - 2200)^2, minimal at
    # t = 105 where both terms are 100^2: d = 100 * sqrt(2) = 141.42 m > 100 m, no NMAC.
    sim, _ = fly(simultaneous(((-2000, 0), (2000, 0)), ((0, -2200), (0, 2000))))
    stats = sim.episode_stats()
    assert int(stats["nmac_count"][0]) == 0
    assert float(stats["mean_min_separation_m"][0]) == pytest.approx(100 * math.sqrt(2), abs=1e-2)


def test_in_trail_spacing_holds_at_constant_speed() -> None:
    # Two flights on one route spawn 20 s apart at 20 m/s: 400 m in trail, for ever.
    sim, _ = fly(simultaneous(((0, 0), (6000, 0)), flights=2))
    stats = sim.episode_stats()
    assert int(stats["nmac_count"][0]) == 0
    assert float(stats["mean_min_separation_m"][0]) == pytest.approx(400.0, abs=1e-2)


def test_in_trail_leader_slowing_down_is_one_nmac() -> None:
    # The leader (slot 0) decelerates to 7.5 m/s, the follower holds 20 m/s: the 400 m gap
    # closes at up to 12.5 m/s and the pair stays inside 100 m while the follower overtakes.
    def codes(t, sim):  # type: ignore[no-untyped-def]
        return torch.tensor([[SLOW, HOLD]])

    sim, events = fly(simultaneous(((0, 0), (6000, 0)), flights=2), codes)
    assert int(sim.episode_stats()["nmac_count"][0]) == 1
    assert sum(events) == 1


def test_merge_into_the_same_point_counts_once_while_flying_together() -> None:
    # A: (-3000,0) -> (3000,0). B joins at the origin from the south-west, 3000 m away:
    # both reach (0,0) at t=150 and then fly the shared leg together, 0 m apart.
    c = 3000 / math.sqrt(2)
    sim, events = fly(simultaneous(((-3000, 0), (3000, 0)), ((-c, -c), (0, 0), (3000, 0))))
    stats = sim.episode_stats()
    assert int(stats["nmac_count"][0]) == 1
    assert sum(events) == 1
    assert float(stats["mean_min_separation_m"][0]) == pytest.approx(0.0, abs=1e-2)


def test_leaving_and_reentering_counts_two_encounters() -> None:
    # The in-trail pair: leader slows until the follower is inside 100 m, then the
    # follower slows (leader speeds up) until they separate, then the leader slows again.
    state = {"phase": 0}

    def codes(t, sim):  # type: ignore[no-untyped-def]
        d = float(torch.linalg.vector_norm(sim.position_m[0, 0] - sim.position_m[0, 1]))
        both = bool(sim.active[0].all())
        if state["phase"] == 0 and both and d < 90:
            state["phase"] = 1
        elif state["phase"] == 1 and d > 300:
            state["phase"] = 2
        if state["phase"] == 1:
            return torch.tensor([[FAST, SLOW]])
        if state["phase"] == 2:  # the follower (now at 7.5 m/s) must speed up to close again
            return torch.tensor([[SLOW, FAST]])
        return torch.tensor([[SLOW, HOLD]])

    sim, events = fly(simultaneous(((0, 0), (9000, 0)), flights=2), codes)
    assert state["phase"] == 2
    assert int(sim.episode_stats()["nmac_count"][0]) == 2
