"""HostBacked attributes (uas_sep_env.simulator.host_state): one value seen as a tensor and as a NumPy
array without copies, whichever side was written last; and the fused simulator step sees
every way a user can change its state tensors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from uas_sep_env.scenario import default_scenario
from uas_sep_env.simulator import sensing_kernel
from uas_sep_env.simulator.core import BatchedAirspace
from uas_sep_env.simulator.host_state import HostBacked, host_array, host_arrays, set_host_array, set_host_arrays


class _Holder:
    value = HostBacked()
    other = HostBacked()


def test_a_tensor_and_its_array_share_memory_both_ways() -> None:
    holder = _Holder()
    tensor = torch.zeros(3)
    holder.value = tensor
    assert holder.value is tensor
    array = host_array(holder, "value")
    assert host_array(holder, "value") is array  # made once
    array[0] = 5.0
    assert float(tensor[0]) == 5.0
    tensor[1] = 7.0
    assert array[1] == 7.0


def test_an_array_becomes_one_tensor_on_first_read() -> None:
    holder = _Holder()
    array = np.arange(4.0)
    set_host_array(holder, "value", array)
    assert host_array(holder, "value") is array
    tensor = holder.value
    assert holder.value is tensor and isinstance(tensor, torch.Tensor)
    tensor[2] = -1.0
    assert array[2] == -1.0


def test_assigning_a_tensor_drops_the_previous_array() -> None:
    holder = _Holder()
    set_host_array(holder, "value", np.zeros(2))
    holder.value = torch.ones(2)
    assert host_array(holder, "value").tolist() == [1.0, 1.0]
    set_host_arrays(holder, {"value": np.full(2, 3.0), "other": np.full(1, 4.0)})
    assert [a.tolist() for a in host_arrays(holder, ("value", "other"))] == [[3.0, 3.0], [4.0]]
    assert holder.other.tolist() == [4.0]
    assert isinstance(_Holder.value, HostBacked)
    assert not hasattr(_Holder(), "value")  # unset reads as a missing attribute


@pytest.mark.skipif(not sensing_kernel.AVAILABLE, reason="numba not installed")
@pytest.mark.parametrize("how", ["in place", "new tensor", "in place on a new tensor"])
def test_the_fused_step_reads_state_the_user_changed(how: str) -> None:
    def run(kernel: str) -> list[torch.Tensor]:
        sim = BatchedAirspace(default_scenario(), num_envs=2, kernel=kernel)
        sim.seed(1)
        sim.reset()
        hold = torch.ones(2, sim.n_flights, dtype=torch.long)
        for _ in range(60):
            sim.step(hold)
        flying = sim.active.clone()
        if how == "in place":
            sim.speed_mps[flying] = 33.0
        elif how == "new tensor":
            sim.speed_mps = torch.where(flying, 33.0, sim.speed_mps)
        else:
            sim.along_m = sim.along_m.clone()
            sim.along_m[flying] += 50.0
        out = []
        for _ in range(30):
            result = sim.step(hold)
            out += [result.observation.clone(), result.reward, sim.speed_mps.clone(), sim.along_m.clone()]
        return out

    fused, reference = run("fused"), run("torch")
    for x, y in zip(fused, reference, strict=True):
        assert torch.equal(x, y)


@pytest.mark.skipif(not sensing_kernel.AVAILABLE, reason="numba not installed")
def test_step_result_fields_are_tensors_on_the_kernels_arrays() -> None:
    sim = BatchedAirspace(default_scenario(), num_envs=1, kernel="fused")
    sim.seed(0)
    sim.reset()
    result = sim.step(torch.ones(1, sim.n_flights, dtype=torch.long))
    for name in ("observation", "active", "reward", "acted", "arrived", "nearest_separation_m",
                 "terminated", "truncated", "cost", "intruder_ids"):
        tensor = getattr(result, name)
        assert isinstance(tensor, torch.Tensor), name
        assert np.shares_memory(tensor.numpy(), host_array(result, name)), name
    assert isinstance(result.nmac.pairs, torch.Tensor) and result.nmac.pairs.shape == (0, 3)
    assert result.nmac.count.dtype == torch.long and result.nmac.per_aircraft.dtype == torch.bool


@pytest.mark.skipif(not sensing_kernel.AVAILABLE, reason="numba not installed")
@pytest.mark.parametrize("num_envs", [1, 32])
def test_observations_keep_their_spare_element(num_envs: int) -> None:
    from uas_sep_env.filters.pairs import has_spare

    sim = BatchedAirspace(default_scenario(), num_envs=num_envs, kernel="fused")
    sim.seed(0)
    sim.reset()
    result = sim.step(torch.ones(num_envs, sim.n_flights, dtype=torch.long))
    assert has_spare(result.observation) and has_spare(sim.observation)
    assert not has_spare(torch.from_numpy(np.zeros(4)[:3]))  # a plain view has none


def test_tensor_of_sees_the_spare_of_a_leading_view_only() -> None:
    from uas_sep_env.simulator.host_state import tensor_of

    base = np.arange(7.0)
    rows = base[:6].reshape(2, 3)
    tensor = tensor_of(rows)
    assert tensor.shape == (2, 3) and tensor.untyped_storage().nbytes() == 7 * 8
    assert tensor_of(base[1:7].reshape(2, 3)).untyped_storage().nbytes() == 6 * 8  # not at the start
    assert tensor_of(np.arange(6.0).reshape(2, 3)).untyped_storage().nbytes() == 6 * 8


@pytest.mark.parametrize("shape", [(1, 65, 44), (3, 4), (2, 1, 3, 5), (0, 44), (5,)])
def test_spare_copy_is_a_contiguous_copy_with_a_spare_element(shape: tuple[int, ...]) -> None:
    from uas_sep_env.filters.pairs import has_spare, spare_copy

    source = torch.randn(shape)
    for x in (source, source.transpose(0, -1)):  # contiguous and strided sources
        copy = spare_copy(x)
        assert torch.equal(copy, x) and copy.is_contiguous() and has_spare(copy)
        assert copy.untyped_storage().nbytes() == (x.numel() + 1) * x.element_size()
        copy[...] = 0.0
        assert x.numel() == 0 or not torch.equal(copy, x)  # a copy, not a view of the source
