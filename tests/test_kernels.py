"""The fused CPU kernels (motion, sensing, safety) equal the torch operators bit for bit: the
sensing kernel on random float geometry (not only grid points), in float32 and float64, and
all three over whole batched episodes with arrivals, spawns, NMACs and resets, where every
output of the simulator must match."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from uas_sep_env.layout import ObservationLayout
from uas_sep_env.simulator import sensing_kernel
from uas_sep_env.simulator.core import BatchedAirspace
from uas_sep_env.simulator.sensing import KERNELS, resolve_kernel, sense

pytestmark = pytest.mark.skipif(not sensing_kernel.AVAILABLE, reason="numba not installed")


def _assert_same(a, b) -> None:
    for name in a._fields:
        x, y = getattr(a, name), getattr(b, name)
        if name == "assessed":  # no sensing filters here
            assert x is None and y is None
        elif name == "pairs":
            for field in ("row", "own_slot", "intruder_slot", "separation_sq_m2", "rank"):
                assert torch.equal(getattr(x, field), getattr(y, field)), field
        else:
            assert x.dtype == y.dtype and x.shape == y.shape, name
            assert torch.equal(x, y), name


@settings(max_examples=80, deadline=None)
@given(b=st.integers(1, 4), n=st.integers(1, 24), k=st.integers(1, 6), seed=st.integers(0, 2**31),
       spread_m=st.sampled_from([50.0, 400.0, 3000.0]), double=st.booleans())
def test_fused_equals_torch_on_random_geometry(b: int, n: int, k: int, seed: int, spread_m: float,
                                               double: bool) -> None:
    g = torch.Generator().manual_seed(seed)
    dtype = torch.float64 if double else torch.float32
    position = (torch.rand(b, n, 2, generator=g, dtype=dtype) - 0.5) * spread_m
    active = torch.rand(b, n, generator=g) < 0.7
    own = tuple(torch.randn(b, n, generator=g, dtype=dtype) * 10 for _ in range(4))
    layout = ObservationLayout(num_intruders=k, sensing_range_m=300.0, max_distance_to_goal_m=1e4)
    _assert_same(sense(layout, position, active, own, "torch"), sense(layout, position, active, own, "fused"))


def test_equal_separations_rank_in_slot_order() -> None:
    # Aircraft 1, 2 and 3 all 100 m from aircraft 0: ties keep slot order in both paths.
    position = torch.tensor([[[0.0, 0.0], [0.0, 100.0], [100.0, 0.0], [0.0, -100.0], [5000.0, 0.0]]])
    active = torch.ones(1, 5, dtype=torch.bool)
    own = tuple(torch.zeros(1, 5) for _ in range(4))
    layout = ObservationLayout(num_intruders=2, sensing_range_m=750.0, max_distance_to_goal_m=1e4)
    fused = sense(layout, position, active, own, "fused")
    assert fused.intruder_ids[0, 0].tolist() == [1, 2]
    _assert_same(sense(layout, position, active, own, "torch"), fused)


def _run(kernel: str, steps: int, dtype: torch.dtype = torch.float32,
         num_envs: int = 4) -> tuple[list[torch.Tensor], int, int]:
    """Every output of a seeded 4-row run with random actions, the NMACs that began and the
    rows reset."""
    sim = BatchedAirspace(_scenario(), num_envs=num_envs, kernel=kernel, dtype=dtype)
    sim.seed(5)
    result = sim.reset()
    actions = torch.Generator().manual_seed(2)
    record = [result.observation.clone(), result.intruder_ids.clone()]
    nmacs = resets = 0
    for _ in range(steps):
        result = sim.step(torch.randint(0, 3, (num_envs, sim.n_flights), generator=actions))
        slots = sim.slot_index()
        # Copies, so the step's own tensors are dropped and their storage can be recycled.
        record += [result.observation.clone(), result.intruder_ids.clone(), result.nearest_separation_m, result.reward,
                   result.cost, result.active, result.acted, result.arrived, result.nmac.per_aircraft,
                   result.nmac.pairs, result.nmac.count, slots.row, slots.slot, slots.group,
                   result.terminated, result.truncated,
                   *(x.clone() for x in (sim.position_m, sim.heading_rad, sim.speed_mps, sim.along_m,
                                         sim.flight_time_s, sim.time_s, sim.speed_changes))]
        nmacs += result.nmac.pairs.shape[0]
        ended = result.terminated | result.truncated
        if bool(ended.any()):
            resets += int(ended.sum())
            sim.reset(ended)
            record += [sim.observation.clone(), sim.intruder_ids.clone()]
    record += list(sim.episode_stats().values())
    return record, nmacs, resets


def _scenario():
    from dataclasses import replace

    from uas_sep_env.scenario import default_scenario

    # Truncated soon after the spawn window, so every row resets within the run.
    return replace(default_scenario(), time_limit_s=1000)


def test_whole_episodes_equal_under_both_kernels() -> None:
    (torch_run, nmacs, resets), (fused_run, *_) = _run("torch", 1300), _run("fused", 1300)
    assert nmacs > 0 and resets >= 4  # the run exercises NMAC events and resets
    assert len(torch_run) == len(fused_run)
    for x, y in zip(torch_run, fused_run, strict=True):
        if x.is_floating_point():
            x, y = x.nan_to_num(-1.0), y.nan_to_num(-1.0)
        assert torch.equal(x, y)


def test_wide_batches_equal_under_both_kernels() -> None:
    # 32 rows: observations and id tables large enough to come from recycled storage.
    (torch_run, *_), (fused_run, *_) = (_run(k, 300, num_envs=32) for k in ("torch", "fused"))
    for x, y in zip(torch_run, fused_run, strict=True):
        if x.is_floating_point():
            x, y = x.nan_to_num(-1.0), y.nan_to_num(-1.0)
        assert torch.equal(x, y)


def test_float64_episodes_equal_under_both_kernels() -> None:
    (torch_run, nmacs, _), (fused_run, *_) = (_run(k, 700, torch.float64) for k in ("torch", "fused"))
    assert nmacs > 0
    for x, y in zip(torch_run, fused_run, strict=True):
        if x.is_floating_point():
            assert x.dtype == torch.float64
            x, y = x.nan_to_num(-1.0), y.nan_to_num(-1.0)
        assert torch.equal(x, y)


def test_kernel_choice_is_validated() -> None:
    assert resolve_kernel("auto", torch.device("cpu")) == "fused"
    assert resolve_kernel("torch", torch.device("cpu")) == "torch"
    assert resolve_kernel("auto", torch.device("meta")) == "torch"
    with pytest.raises(ValueError, match="kernel must be one of"):
        resolve_kernel("numba", torch.device("cpu"))
    with pytest.raises(ValueError, match="runs on the CPU"):
        resolve_kernel("fused", torch.device("meta"))
    assert set(KERNELS) == {"auto", "torch", "fused"}
    with pytest.raises(ValueError, match="kernel must be one of"):
        BatchedAirspace(_scenario(), kernel="fast")


def test_without_numba_auto_falls_back_to_torch(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sensing_kernel, "AVAILABLE", False)
    assert resolve_kernel("auto", torch.device("cpu")) == "torch"
    with pytest.raises(ValueError, match="numba is not installed"):
        resolve_kernel("fused", torch.device("cpu"))
    assert BatchedAirspace(_scenario()).kernel == "torch"


def test_gym_env_equal_under_both_kernels() -> None:
    import gymnasium as gym
    import numpy as np

    import uas_sep_env  # noqa: F401

    runs = []
    for kernel in ("torch", "fused"):
        env = gym.make("UASSep-v0", kernel=kernel, scenario=_scenario())
        obs, info = env.reset(seed=3)
        rng = np.random.default_rng(1)
        frames = [obs["observation"], info["positions_m"]]
        for _ in range(1100):
            obs, reward, terminated, truncated, info = env.step(rng.integers(0, 3, 65))
            frames += [obs["observation"], obs["active"], np.array([reward, info["cost"]]),
                       info["nearest_separation_m"], info["intruder_ids"], info["nmac_pairs"]]
            if terminated or truncated:
                frames += [np.array(sorted(info["episode_stats"].items()), dtype=object)]
                obs, info = env.reset()
        runs.append(frames)
    assert len(runs[0]) == len(runs[1])
    for x, y in zip(*runs, strict=True):
        np.testing.assert_array_equal(x, y)
