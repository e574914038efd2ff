"""Random scenarios for training: valid, seeded, and usable by the simulator."""

from __future__ import annotations

import pytest
import torch

from uas_sep_env.scenario_generator import RandomScenarios
from uas_sep_env.simulator.core import BatchedAirspace


def test_draws_are_valid_and_seeded() -> None:
    source = RandomScenarios()
    a = [source.sample(torch.Generator().manual_seed(s)) for s in range(20)]
    b = [source.sample(torch.Generator().manual_seed(s)) for s in range(20)]
    assert a == b
    assert len({s.routes for s in a}) == 20
    for s in a:
        assert s.n_flights == 65
        assert s.max_waypoints - 1 <= source.max_segments
        assert s.max_route_length_m <= source.max_route_length_m
        assert source.min_routes <= len(s.routes) <= source.max_routes


def test_simulator_draws_a_new_scenario_per_episode() -> None:
    sim = BatchedAirspace(RandomScenarios(), num_envs=2)
    sim.seed(0)
    sim.reset()
    first = list(sim.scenarios)
    assert first[0] != first[1]
    sim.reset()
    assert sim.scenarios[0] != first[0]
    for _ in range(50):
        sim.step(torch.ones(2, 65, dtype=torch.long))


@pytest.mark.parametrize("kwargs", [{"min_routes": 5, "max_routes": 4}, {"n_flights": 3},
                                    {"merge_probability": 1.5}, {"spawn_window_range_s": (100.0, 50.0)}])
def test_bad_generator_parameters(kwargs) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError):
        RandomScenarios(**kwargs)
