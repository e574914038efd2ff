"""The batched simulator: determinism, batching, episode end, bounds, partial resets."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from uas_sep_env.constants import MAX_SPEED_MPS, MIN_SPEED_MPS, NMAC_DISTANCE_M
from uas_sep_env.scenario import Route, Scenario, default_scenario
from uas_sep_env.simulator.core import BatchedAirspace


def rollout(sim: BatchedAirspace, steps: int, seed: int = 0) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    out = [sim.reset().observation.clone()]
    for _ in range(steps):
        codes = torch.randint(0, 3, (sim.num_envs, sim.n_flights), generator=g)
        out.append(sim.step(codes).observation.clone())
    return out


def test_same_seed_same_trajectory_different_seed_different() -> None:
    a, b, c = (BatchedAirspace(default_scenario(), num_envs=2) for _ in range(3))
    a.seed(7)
    b.seed(7)
    c.seed(8)
    ta, tb, tc = rollout(a, 200), rollout(b, 200), rollout(c, 200)
    assert all(torch.equal(x, y) for x, y in zip(ta, tb, strict=True))
    assert not all(torch.equal(x, y) for x, y in zip(ta, tc, strict=True))


def test_batched_row_equals_single_simulator_seeded_alike() -> None:
    batch = BatchedAirspace(default_scenario(), num_envs=3)
    batch.seed(10)  # row b is seeded 10 + b
    g = torch.Generator().manual_seed(0)
    codes = torch.randint(0, 3, (150, 3, 65), generator=g)
    batch.reset()
    singles = [BatchedAirspace(default_scenario(), num_envs=1) for _ in range(3)]
    for b, s in enumerate(singles):
        s.seed(10 + b)
        s.reset()
    for t in range(150):
        rb = batch.step(codes[t])
        for b, s in enumerate(singles):
            rs = s.step(codes[t, b : b + 1])
            assert torch.equal(rb.observation[b], rs.observation[0])
            assert torch.equal(rb.reward[b], rs.reward[0])


def test_full_episode_terminates_with_every_flight_completed() -> None:
    sim = BatchedAirspace(default_scenario(), num_envs=2)
    sim.seed(0)
    sim.reset()
    hold = torch.ones(2, 65, dtype=torch.long)
    for _ in range(3000):
        r = sim.step(hold)
        if bool(r.terminated.all()):
            break
    assert bool(r.terminated.all()) and not bool(r.truncated.any())
    stats = sim.episode_stats()
    assert stats["flights_completed"].tolist() == [65, 65]
    # Holding cruise speed, flight time equals the nominal time (delay 0 up to the step).
    assert torch.allclose(stats["mean_delay_s"], torch.zeros(2), atol=1e-3)
    assert (stats["nmac_count"] > 5).all(), "the default traffic must be a real separation test"


def test_time_limit_truncates() -> None:
    s = Scenario("slow", (Route("r", ((0, 0), (5000, 0)), 1),), spawn_window_s=1.0, time_limit_s=100)
    sim = BatchedAirspace(s)
    sim.reset()
    for t in range(100):
        r = sim.step(torch.zeros(1, 1, dtype=torch.long))
        assert bool(r.truncated[0]) == (t == 99)
    assert not bool(r.terminated[0])


def test_step_before_reset_raises() -> None:
    with pytest.raises(RuntimeError, match="reset"):
        BatchedAirspace(default_scenario()).step(torch.ones(1, 65, dtype=torch.long))


def test_speeds_observation_bounds_and_inactive_rows_under_random_actions() -> None:
    sim = BatchedAirspace(default_scenario(), num_envs=4)
    sim.seed(3)
    sim.reset()
    low, high = (torch.as_tensor(x) for x in sim.layout.bounds())
    g = torch.Generator().manual_seed(1)
    valid_col = [sim.layout.intruder_column(k, "valid") for k in range(sim.layout.num_intruders)]
    for _ in range(600):
        r = sim.step(torch.randint(0, 3, (4, 65), generator=g))
        flying = sim.speed_mps[sim.active]
        assert ((flying >= MIN_SPEED_MPS) & (flying <= MAX_SPEED_MPS)).all()
        assert ((r.observation >= low) & (r.observation <= high)).all()
        assert (r.observation[~r.active] == 0).all()
        valid = r.observation[..., valid_col]
        assert ((valid == 0) | (valid == 1)).all()
        # Nearest-first ordering of valid intruder slots.
        _, intruders = sim.layout.split(r.observation)
        dist = torch.linalg.vector_norm(intruders[..., :2], dim=-1).masked_fill(intruders[..., 4] == 0, float("inf"))
        assert (dist[..., 1:] >= dist[..., :-1] - 1e-3).all()


def test_no_flight_is_born_in_conflict_even_behind_a_slow_leader() -> None:
    sim = BatchedAirspace(default_scenario(), num_envs=4)
    sim.seed(11)
    sim.reset()
    slow = torch.zeros(4, 65, dtype=torch.long)  # everybody decelerates to 7.5 m/s
    for _ in range(1000):
        before = sim.spawned.clone()
        r = sim.step(slow)
        born = sim.spawned & ~before
        assert (r.nearest_separation_m[born] > NMAC_DISTANCE_M).all()


def test_partial_reset_leaves_other_rows_untouched() -> None:
    sim = BatchedAirspace(default_scenario(), num_envs=3)
    sim.seed(0)
    sim.reset()
    for _ in range(50):
        sim.step(torch.ones(3, 65, dtype=torch.long))
    before = sim.observation.clone()
    nmac = sim.safety.nmac_count.clone()
    sim.reset(torch.tensor([False, True, False]))
    assert torch.equal(sim.observation[[0, 2]], before[[0, 2]])
    assert torch.equal(sim.safety.nmac_count[[0, 2]], nmac[[0, 2]])
    assert float(sim.time_s[1]) == 0.0 and float(sim.time_s[0]) == 50.0


def test_returned_tensors_are_not_mutated_by_later_resets() -> None:
    sim = BatchedAirspace(default_scenario(), num_envs=2)
    sim.seed(0)
    sim.reset()
    r = sim.step(torch.ones(2, 65, dtype=torch.long))
    snapshot = (r.observation.clone(), r.active.clone())
    sim.reset()
    assert torch.equal(r.observation, snapshot[0]) and torch.equal(r.active, snapshot[1])


@pytest.mark.parametrize("bad", [0, -1, 2.5, True])
def test_bad_num_envs(bad) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match="num_envs"):
        BatchedAirspace(default_scenario(), num_envs=bad)


def test_random_actions_episode_stats_are_consistent() -> None:
    sim = BatchedAirspace(default_scenario(), num_envs=1)
    sim.seed(0)
    rows = rollout(sim, 400)
    stats = sim.episode_stats()
    assert int(stats["speed_changes"][0]) > 0
    assert np.isfinite(float(stats["mean_min_separation_m"][0]))
    assert len(rows) == 401


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_cpu() -> None:  # pragma: no cover - no GPU in CI
    cpu = BatchedAirspace(default_scenario(), num_envs=2)
    gpu = BatchedAirspace(default_scenario(), num_envs=2, device="cuda")
    cpu.seed(0)
    gpu.seed(0)
    a, b = rollout(cpu, 100), rollout(gpu, 100)
    assert all(torch.allclose(x, y.cpu(), atol=1e-3) for x, y in zip(a, b, strict=True))
