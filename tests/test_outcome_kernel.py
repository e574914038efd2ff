"""The fused default reward and cost (uas_sep_env.simulator.outcome_kernel) equal the torch functions
bit for bit: on random outcomes with random parameters in float32 and float64, and over whole
episodes of the simulator whose reward and cost switch on every optional term."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from uas_sep_env.cost import NMACCost
from uas_sep_env.reward import SeparationReward, StepOutcome
from uas_sep_env.simulator import outcome_kernel, sensing_kernel
from uas_sep_env.simulator.core import BatchedAirspace

pytestmark = pytest.mark.skipif(not sensing_kernel.AVAILABLE, reason="numba not installed")

# Awkward values on purpose: hypothesis favours simple floats (0, 1, 0.5, ...) whose products
# are exact in any precision and would hide a wrongly widened intermediate.
_weights = st.sampled_from([0.0, 0.1, 1e-3, 1.0 / 3.0, 0.7, 2.3]) | st.floats(0.0, 5.0, allow_nan=False)


@st.composite
def _functions(draw: st.DrawFn) -> tuple[SeparationReward, NMACCost]:
    reward = SeparationReward(
        nmac_penalty=draw(_weights), conflict_radius_m=draw(st.floats(100.5, 2000.0)),
        conflict_penalty=draw(_weights), speed_change_penalty=draw(_weights),
        nmac_entry_penalty=draw(_weights), slow_flight_weight=draw(_weights),
        fast_flight_weight=draw(_weights))
    if draw(st.booleans()):
        cost = NMACCost(nmac_cost=draw(_weights), proximity_radius_m=draw(st.floats(1.0, 2000.0)),
                        proximity_cost=draw(_weights))
    else:
        cost = NMACCost(nmac_cost=draw(_weights))
    return reward, cost


def _outcome(seed: int, b: int, n: int, dtype: torch.dtype) -> StepOutcome:
    g = torch.Generator().manual_seed(seed)
    nearest = torch.rand(b, n, generator=g, dtype=dtype) * 700.0
    special = torch.tensor([float("inf"), 100.0, 300.0, 0.0, 99.99999, 150.0], dtype=dtype)
    pick = torch.rand(b, n, generator=g) < 0.3
    nearest = torch.where(pick, special[torch.randint(0, len(special), (b, n), generator=g)], nearest)
    count = torch.randint(0, 7, (b, n), generator=g) * (torch.rand(b, n, generator=g) < 0.2)
    return StepOutcome(
        nearest_separation_m=nearest,
        speed_change=torch.randint(-1, 2, (b, n), generator=g).to(dtype),
        acted=torch.rand(b, n, generator=g) < 0.8,
        speed_mps=7.5 + torch.rand(b, n, generator=g, dtype=dtype) * 28.5,
        nmac_started=count > 0,
        arrived=torch.rand(b, n, generator=g) < 0.1,
        nmac_started_count=count,
    )


def _fused(coefficients: outcome_kernel.OutcomeCoefficients, o: StepOutcome):
    return outcome_kernel.reward_and_cost(
        coefficients, o.nearest_separation_m.numpy(), o.speed_change.numpy(), o.acted.numpy(),
        o.speed_mps.numpy(), o.nmac_started.numpy(), o.nmac_started_count.numpy(), o.arrived.numpy())


@settings(max_examples=150, deadline=None)
@given(functions=_functions(), seed=st.integers(0, 2**31), b=st.integers(1, 3), n=st.integers(1, 70),
       double=st.booleans())
def test_kernel_equals_the_torch_functions(functions, seed: int, b: int, n: int, double: bool) -> None:
    reward_fn, cost_fn = functions
    dtype = torch.float64 if double else torch.float32
    outcome = _outcome(seed, b, n, dtype)
    coefficients = outcome_kernel.coefficients(reward_fn, cost_fn, dtype)
    assert coefficients is not None
    reward, cost, any_cost = _fused(coefficients, outcome)
    expected_reward, expected_cost = reward_fn(outcome), cost_fn(outcome)
    assert reward.dtype == cost.dtype == outcome.nearest_separation_m.numpy().dtype
    assert torch.equal(torch.from_numpy(reward), expected_reward)
    assert torch.equal(torch.from_numpy(cost), expected_cost)
    assert any_cost == bool((expected_cost != 0).any())


def test_only_the_exact_default_types_in_float32_or_float64_take_the_kernel(
        monkeypatch: pytest.MonkeyPatch) -> None:
    class Louder(SeparationReward):
        def __call__(self, outcome: StepOutcome) -> torch.Tensor:
            return 2 * super().__call__(outcome)

    reward, cost = SeparationReward(), NMACCost()
    assert outcome_kernel.coefficients(reward, cost, torch.float32) is not None
    assert outcome_kernel.coefficients(reward, cost, torch.float64) is not None
    assert outcome_kernel.coefficients(reward, cost, torch.float16) is None
    assert outcome_kernel.coefficients(Louder(), cost, torch.float32) is None
    assert outcome_kernel.coefficients(reward, lambda o: o.speed_mps * 0, torch.float32) is None
    monkeypatch.setattr(outcome_kernel, "AVAILABLE", False)
    assert outcome_kernel.coefficients(reward, cost, torch.float32) is None


class _HalfReward:
    """A reward the kernel does not know (the fused step must call it)."""

    def __call__(self, outcome: StepOutcome) -> torch.Tensor:
        return torch.where(outcome.acted, -0.5 * outcome.speed_change.abs() - outcome.nmac_count, 0.0)


def _episode(kernel: str, **functions) -> list[torch.Tensor]:
    from uas_sep_env.scenario import default_scenario

    scenario = dataclasses.replace(default_scenario(), time_limit_s=1000)
    sim = BatchedAirspace(scenario, num_envs=3, kernel=kernel, **functions)
    sim.seed(11)
    sim.reset()
    actions = torch.Generator().manual_seed(4)
    record = []
    for _ in range(1050):
        result = sim.step(torch.randint(0, 3, (3, sim.n_flights), generator=actions))
        record += [result.reward, result.cost, sim.episode_cost.clone(), result.terminated, result.truncated]
        ended = result.terminated | result.truncated
        if bool(ended.any()):
            sim.reset(ended)
    return record


@pytest.mark.parametrize("functions", [
    {"reward_fn": SeparationReward(nmac_entry_penalty=2.0, slow_flight_weight=0.3, fast_flight_weight=0.1),
     "cost_fn": NMACCost(nmac_cost=0.7, proximity_radius_m=400.0, proximity_cost=0.05)},
    {"reward_fn": _HalfReward()},
], ids=["every-term", "custom-reward"])
def test_episodes_equal_under_both_kernels(functions) -> None:
    fused, reference = _episode("fused", **functions), _episode("torch", **functions)
    assert any(bool(x.any()) for x in fused[1::5])  # costs occurred
    assert any(bool(x.any()) for x in fused[4::5])  # rows were truncated and reset
    for x, y in zip(fused, reference, strict=True):
        assert torch.equal(x, y)


def test_reward_and_cost_return_new_arrays() -> None:
    outcome = _outcome(0, 1, 5, torch.float32)
    coefficients = outcome_kernel.coefficients(SeparationReward(), NMACCost(), torch.float32)
    first, second = _fused(coefficients, outcome)[0], _fused(coefficients, outcome)[0]
    assert not np.shares_memory(first, second)
