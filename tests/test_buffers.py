"""Recycled per-step buffers: reused only when nothing references them, so tensors the
simulator handed out never change afterwards."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from uas_sep_env.scenario import default_scenario
from uas_sep_env.simulator.buffers import RecycledBuffers
from uas_sep_env.simulator.core import BatchedAirspace

CPU = torch.device("cpu")


def test_unreferenced_buffer_is_reused_and_zeroed() -> None:
    pool = RecycledBuffers(keep=2, min_bytes=0)
    first = pool.zeros(100, torch.float32, CPU)
    first.fill_(7.0)
    address = first.data_ptr()
    del first
    again = pool.zeros(100, torch.float32, CPU)
    assert again.data_ptr() == address and bool((again == 0).all())


@pytest.mark.parametrize("holder", ["tensor", "view", "numpy", "list"])
def test_referenced_buffer_is_never_reused(holder: str) -> None:
    pool = RecycledBuffers(keep=2, min_bytes=0)
    out = pool.zeros(100, torch.float32, CPU)
    out.fill_(3.0)
    held = {"tensor": lambda: out, "view": lambda: out[10:20].view(2, 5), "numpy": lambda: out.numpy(),
            "list": lambda: [out]}[holder]()
    if holder != "tensor":
        del out
    other = pool.zeros(100, torch.float32, CPU)
    other.fill_(9.0)
    values = held[0] if holder == "list" else held
    assert np.all(np.asarray(values) == 3.0)


def test_empty_buffers_are_recycled_like_filled_ones() -> None:
    pool = RecycledBuffers(keep=2, min_bytes=0)
    first = pool.empty(100, torch.int64, CPU)
    first.fill_(5)
    held = pool.empty(100, torch.int64, CPU)  # first is still referenced: a new buffer
    assert held.data_ptr() != first.data_ptr()
    address = first.data_ptr()
    del first
    again = pool.empty(100, torch.int64, CPU)  # contents undefined: the old ones here
    assert again.data_ptr() == address and bool((again == 5).all())
    assert pool.full(100, 2, torch.int64, CPU).data_ptr() not in (again.data_ptr(), held.data_ptr())


def test_keep_bounds_the_pool_and_is_validated() -> None:
    pool = RecycledBuffers(keep=1, min_bytes=0)
    held = [pool.zeros(10, torch.float32, CPU) for _ in range(3)]
    assert len({t.data_ptr() for t in held}) == 3
    with pytest.raises(ValueError, match="keep"):
        RecycledBuffers(keep=-1)
    with pytest.raises(ValueError, match="min_bytes"):
        RecycledBuffers(min_bytes=-1)


def test_small_buffers_are_not_pooled() -> None:
    pool = RecycledBuffers(keep=2, min_bytes=1024)
    small = pool.zeros(16, torch.float32, CPU)  # 64 bytes
    large = pool.zeros(1024, torch.float32, CPU)  # 4 KiB
    assert bool((small == 0).all()) and bool((large == 0).all())
    assert [t.numel() for t in pool._pool] == [1024]


def test_observations_handed_out_never_change() -> None:
    sim = BatchedAirspace(default_scenario(), num_envs=32)  # rows large enough to recycle
    sim.seed(0)
    sim.reset()
    hold = torch.ones(32, sim.n_flights, dtype=torch.long)
    kept, copies, ids, id_copies = [], [], [], []
    for t in range(400):
        result = sim.step(hold)
        if t % 50 == 0:  # every 50th observation is held, the others are dropped at once
            kept.append(result.observation)
            copies.append(result.observation.clone())
            ids.append(result.intruder_ids)
            id_copies.append(result.intruder_ids.clone())
    assert any(bool((c != 0).any()) for c in copies) and any(bool((c >= 0).any()) for c in id_copies)
    for held, copy in zip(kept + ids, copies + id_copies, strict=True):
        assert torch.equal(held, copy)


def test_dropped_observations_recycle_storage() -> None:
    sim = BatchedAirspace(default_scenario(), num_envs=32)  # rows large enough to recycle
    sim.seed(0)
    sim.reset()
    hold = torch.ones(32, sim.n_flights, dtype=torch.long)
    addresses = {sim.step(hold).observation.data_ptr() for _ in range(20)}
    assert len(addresses) <= 2  # the current step's rows and the previous one's, in turn
