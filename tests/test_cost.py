"""The safety cost: equals the NMAC-start events, zero without NMAC, per-aircraft sums to the
team cost, in every adapter; custom cost functions; checks at construction."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import uas_sep_env  # noqa: F401
from uas_sep_env import UASSepTorchEnv
from uas_sep_env.cost import NMACCost
from uas_sep_env.reward import StepOutcome

HOLD = np.ones(65, dtype=np.int64)


def test_cost_equals_nmac_starts_in_the_gym_env() -> None:
    env = gym.make("UASSep-v0")
    env.reset(seed=0)
    total, starts, quiet_steps = 0.0, 0, 0
    while True:
        _, _, terminated, truncated, info = env.step(HOLD)
        assert info["cost"] == pytest.approx(float(info["agent_costs"].sum()))
        assert info["cost"] == pytest.approx(len(info["nmac_pairs"]))
        per = np.zeros(65)
        for i, j in info["nmac_pairs"]:
            per[i] += 0.5
            per[j] += 0.5
        assert np.allclose(info["agent_costs"], per)
        quiet_steps += int(len(info["nmac_pairs"]) == 0 and info["cost"] == 0.0)
        total += info["cost"]
        starts += len(info["nmac_pairs"])
        if terminated or truncated:
            break
    assert starts > 5, "hold-speed traffic has NMACs"
    assert total == starts == info["episode_stats"]["nmac_count"] == info["episode_stats"]["episode_cost"]
    assert quiet_steps > 100


def test_cost_in_the_torchrl_and_vector_envs() -> None:
    env = UASSepTorchEnv(num_envs=2, seed=0)

    def hold(td):  # type: ignore[no-untyped-def]
        return td.set(("agents", "action"), torch.ones(2, 65, dtype=torch.long))

    rollout = env.rollout(900, hold, break_when_any_done=False)
    cost = rollout["next", "agents", "cost"].squeeze(-1)
    nmac = rollout["next", "agents", "info", "nmac"].squeeze(-1)
    assert (cost[~nmac] == 0).all() and (cost[nmac] > 0).all()
    assert torch.equal(cost.sum((1, 2)).long(), rollout["next", "info", "nmac_count"][:, -1])
    assert torch.allclose(rollout["next", "info", "episode_cost"][:, -1], cost.sum((1, 2)))
    venv = gym.make_vec("UASSep-v0", num_envs=2, vectorization_mode="vector_entry_point")
    venv.reset(seed=0)
    totals = np.zeros(2)
    for _ in range(900):
        *_, info = venv.step(np.ones((2, 65), dtype=np.int64))
        assert np.allclose(info["cost"], info["agent_costs"].sum(-1))
        totals += info["cost"]
    assert np.allclose(totals, cost.sum((1, 2)).numpy())


def test_proximity_cost_and_custom_cost_fn() -> None:
    proximity = NMACCost(nmac_cost=0.0, proximity_radius_m=300.0, proximity_cost=1.0)
    env = gym.make("UASSep-v0", cost_fn=proximity)
    env.reset(seed=1)
    for _ in range(400):
        *_, info = env.step(HOLD)
        inside = (info["nearest_separation_m"] < 300.0) & info["acted"]
        assert np.array_equal(info["agent_costs"] > 0, inside)


@pytest.mark.parametrize(("kwargs", "error"), [
    ({"nmac_cost": -1.0}, ValueError), ({"nmac_cost": float("nan")}, ValueError),
    ({"proximity_radius_m": 0.0}, ValueError), ({"proximity_cost": 1.0}, ValueError),
    ({"nmac_cost": "1"}, TypeError),
])
def test_bad_cost_parameters(kwargs: dict, error: type) -> None:
    with pytest.raises(error):
        NMACCost(**kwargs)


@pytest.mark.parametrize(("fn", "error", "match"), [
    (42, TypeError, "callable"),
    (lambda o: torch.zeros(3), ValueError, "shape"),
    (lambda o: torch.zeros_like(o.speed_mps, dtype=torch.long), TypeError, "floating"),
    (lambda o: o.speed_mps * float("nan"), ValueError, "non-finite"),
    (lambda o: 1 / 0, TypeError, "failed"),
])
def test_reward_and_cost_functions_are_checked_at_construction(fn, error, match) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(error, match=match):
        UASSepTorchEnv(num_envs=2, cost_fn=fn)
    with pytest.raises(error, match="reward_fn"):
        gym.make("UASSep-v0", reward_fn=fn)


def test_quiet_outcome() -> None:
    outcome = StepOutcome.empty(2, 3)
    assert (NMACCost()(outcome) == 0).all()
