"""StageContext: deferred truth and step are made once, on first read, and shared along a
chain of stages; the adapters' contexts hold the simulator's state of their step."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from uas_sep_env.wrappers import GNSSDegradation

import uas_sep_env  # noqa: F401
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.stages.context import StageContext, Truth


def _rows() -> tuple[torch.Tensor, torch.Tensor, ObservationLayout]:
    layout = ObservationLayout(num_intruders=2)
    return torch.zeros(1, 3, layout.size), torch.zeros(1, 3, dtype=torch.bool), layout


def test_deferred_values_are_made_once_on_first_read_and_shared() -> None:
    calls = {"truth": 0, "step": 0}
    truth = Truth(*(torch.zeros(1, 3) for _ in range(4)))

    def make_truth() -> Truth:
        calls["truth"] += 1
        return truth

    def make_step() -> torch.Tensor:
        calls["step"] += 1
        return torch.tensor([7])

    observation, active, layout = _rows()
    ctx = StageContext(observation, active, layout, truth=make_truth, step=make_step)
    inner = ctx.with_observation(observation.clone())
    assert calls == {"truth": 0, "step": 0}  # nothing made until read
    assert inner.truth is truth and ctx.truth is truth and ctx.require_truth("x") is truth
    assert int(inner.step) == 7 and int(ctx.step) == 7
    assert calls == {"truth": 1, "step": 1}  # once for the whole chain


def test_plain_values_and_none_still_work() -> None:
    observation, active, layout = _rows()
    step = torch.tensor([3])
    ctx = StageContext(observation, active, layout, step=step)
    assert ctx.step is step and ctx.truth is None


def test_a_wrapper_context_holds_the_truth_of_its_step() -> None:
    env = GNSSDegradation(gym.make("UASSep-v0"), R=0.5)
    env.reset(seed=0)
    hold = np.ones(65, dtype=np.int64)
    for _ in range(30):
        env.step(hold)
    airspace = env.unwrapped.airspace
    obs = env.unwrapped._obs(airspace.step(torch.ones(1, 65, dtype=torch.long)))
    ctx = env._context(obs, {"intruder_ids": airspace.intruder_ids[0].numpy()})
    expected = Truth.of(airspace)
    assert torch.equal(ctx.truth.position_m, expected.position_m)
    assert torch.equal(ctx.step, airspace.time_s.long())
