"""The Safety-Gymnasium six-tuple adapter: a rollout written as Safety-Gymnasium user code is
written, equal to the plain env step for step; the vector twin; a custom cost; errors."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from uas_sep_env.wrappers import GNSSDegradation, SafetyGymnasiumStep
from uas_sep_env.wrappers.vector import GNSSDegradation as VectorGNSSDegradation
from uas_sep_env.wrappers.vector import SafetyGymnasiumStep as VectorSafetyGymnasiumStep

import uas_sep_env  # noqa: F401
from uas_sep_env.cost import NMACCost


def test_safety_gymnasium_style_rollout() -> None:
    # As in Safety-Gymnasium's README: obs, reward, cost, terminated, truncated, info = env.step(act)
    env = SafetyGymnasiumStep(GNSSDegradation(gym.make("UASSep-v0"), R=0.5))
    reference = GNSSDegradation(gym.make("UASSep-v0"), R=0.5)
    env.action_space.seed(0)
    obs, info = env.reset(seed=3)
    ref_obs, _ = reference.reset(seed=3)
    ep_ret, ep_cost, ep_len = 0.0, 0.0, 0
    while True:
        act = env.action_space.sample()
        obs, reward, cost, terminated, truncated, info = env.step(act)
        ref_obs, ref_reward, ref_terminated, ref_truncated, ref_info = reference.step(act)
        assert isinstance(cost, float) and cost >= 0.0
        assert cost == ref_info["cost"] == pytest.approx(float(info["agent_costs"].sum()))
        assert reward == ref_reward and (terminated, truncated) == (ref_terminated, ref_truncated)
        np.testing.assert_array_equal(obs["observation"], ref_obs["observation"])
        ep_ret += float(reward)
        ep_cost += cost
        ep_len += 1
        if terminated or truncated:
            break
    stats = info["episode_stats"]
    assert ep_cost == stats["nmac_count"] == stats["episode_cost"]
    assert ep_cost > 0, "random speeds under R = 0.5 meet NMACs"
    obs, info = env.reset()  # the reset of the convention: (obs, info)
    assert "observation" in obs and isinstance(info, dict)
    assert env.spec is not None and env.spec.additional_wrappers[-1].name == "SafetyGymnasiumStep"


def test_vector_twin_and_custom_cost() -> None:
    proximity = NMACCost(nmac_cost=0.0, proximity_radius_m=400.0, proximity_cost=1.0)
    envs = VectorSafetyGymnasiumStep(VectorGNSSDegradation(
        gym.make_vec("UASSep-v0", num_envs=3, vectorization_mode="vector_entry_point", cost_fn=proximity), R=0.25))
    single = SafetyGymnasiumStep(GNSSDegradation(gym.make("UASSep-v0", cost_fn=proximity), R=0.25))
    envs.reset(seed=0)
    single.reset(seed=1)  # sub-env 1 replays the single env seeded seed + 1
    total = np.zeros(3)
    for _ in range(300):
        _, rewards, costs, terminations, truncations, infos = envs.step(np.ones((3, 65), dtype=np.int64))
        _, _, cost, *_ = single.step(np.ones(65, dtype=np.int64))
        assert costs.shape == (3,) and costs.dtype == np.float64
        np.testing.assert_array_equal(costs, infos["cost"])
        assert costs[1] == pytest.approx(cost)
        total += costs
    assert (total > 0).all(), "hold-speed traffic comes within 400 m"


def test_missing_cost_and_bad_key() -> None:
    env = SafetyGymnasiumStep(gym.make("UASSep-v0"), cost_key="no_such_cost")
    env.reset(seed=0)
    with pytest.raises(KeyError, match="no_such_cost"):
        env.step(np.ones(65, dtype=np.int64))
    with pytest.raises(TypeError, match="cost_key"):
        SafetyGymnasiumStep(gym.make("UASSep-v0"), cost_key="")
