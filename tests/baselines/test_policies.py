"""Every baseline speaks the same interface; the rule-based policy resolves easy traffic."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from uas_sep_env.baselines import HoldSpeed, Policy, RandomPolicy, RuleBasedConfig, RuleBasedPolicy
from uas_sep_env.baselines.ppo import PPOPolicy, make_networks

import uas_sep_env  # noqa: F401  (registers UASSep-v0)
from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv


def _policies(layout) -> list[Policy]:  # type: ignore[no-untyped-def]
    actor, critic = make_networks(layout)
    return [
        HoldSpeed(),
        RandomPolicy(seed=3),
        RuleBasedPolicy(layout),
        PPOPolicy(actor, critic, deterministic=True),
        PPOPolicy(actor, deterministic=False),
    ]


def test_gym_interface(tiny_scenario) -> None:  # type: ignore[no-untyped-def]
    env = gym.make("UASSep-v0", scenario=tiny_scenario)
    obs, _ = env.reset(seed=0)
    layout = env.unwrapped.layout
    for policy in _policies(layout):
        for _ in range(30):
            action = policy(obs)
            assert isinstance(action, np.ndarray) and action.dtype == np.int64
            assert action.shape == (tiny_scenario.n_flights,)
            assert env.action_space.contains(action)
            obs, *_ = env.step(action)
        # a bare (N, F) array works too
        assert policy(obs["observation"]).shape == (tiny_scenario.n_flights,)


def test_tensordict_interface_and_module(tiny_scenario) -> None:  # type: ignore[no-untyped-def]
    env = UASSepTorchEnv(num_envs=3, scenario=tiny_scenario, seed=1)
    for policy in _policies(env.layout):
        td = env.reset()
        out = policy(td)
        assert out.get(("agents", "action")).shape == (3, tiny_scenario.n_flights)
        assert out.get(("agents", "action")).dtype == torch.int64
        rollout = env.rollout(20, policy.as_module())
        assert rollout.get(("agents", "action")).shape == (3, 20, tiny_scenario.n_flights)


def test_bad_inputs_raise(tiny_scenario) -> None:  # type: ignore[no-untyped-def]
    env = UASSepTorchEnv(num_envs=1, scenario=tiny_scenario)
    policy = RuleBasedPolicy(env.layout)
    with pytest.raises(ValueError, match="features"):
        policy(np.zeros((6, 3), dtype=np.float32))
    with pytest.raises(TypeError):
        policy("not an observation")
    with pytest.raises(TypeError):
        RandomPolicy(seed=1.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        RandomPolicy(probabilities=(0.5, 0.5, 0.5))
    with pytest.raises(ValueError):
        RuleBasedConfig(lookahead_s=-1.0)


def test_random_policy_is_seeded_and_own_generator() -> None:
    obs = np.zeros((2, 10, 44), dtype=np.float32)
    a, b = RandomPolicy(seed=7), RandomPolicy(seed=7)
    torch.manual_seed(0)
    first = a(obs)
    torch.manual_seed(123)  # the global RNG must not matter
    assert np.array_equal(first, b(obs))
    a.reset(7)
    assert np.array_equal(a(obs), first)
    assert set(np.unique(RandomPolicy(seed=1)(np.zeros((500, 44), np.float32)))) == {0, 1, 2}


def test_hold_speed_holds() -> None:
    assert (HoldSpeed()(np.zeros((4, 44), np.float32)) == 1).all()


def test_rule_based_resolves_a_head_on_merge() -> None:
    """Two aircraft in trail, the trailer faster: the trailer slows, the leader speeds up."""
    from uas_sep_env.layout import ObservationLayout

    layout = ObservationLayout()
    obs = np.zeros((2, layout.size), np.float32)
    speed, heading = layout.own_index("speed"), layout.own_index("heading")
    obs[0, speed], obs[1, speed] = 25.0, 20.0  # 0 trails 1, closing at 5 m/s
    j = {
        n: layout.intruder_column(0, n)
        for n in ("rel_east", "rel_north", "speed", "heading", "valid")
    }
    obs[0, [j["rel_east"], j["speed"], j["valid"]]] = (200.0, 20.0, 1.0)
    obs[1, [j["rel_east"], j["speed"], j["valid"]]] = (-200.0, 25.0, 1.0)
    obs[:, heading] = 0.0
    action = RuleBasedPolicy(layout)(obs)
    assert action.tolist() == [0, 2]


def test_rule_based_beats_hold_on_crossing_traffic(tiny_scenario) -> None:  # type: ignore[no-untyped-def]
    """A simple heuristic must not do worse than no control on easy crossing traffic."""
    from uas_sep_env.apps.evaluation import evaluate

    layout = UASSepTorchEnv(num_envs=1, scenario=tiny_scenario).layout
    hold = evaluate(HoldSpeed(), episodes=8, seed=0, scenario=tiny_scenario, progress=False)
    rule = evaluate(
        RuleBasedPolicy(layout), episodes=8, seed=0, scenario=tiny_scenario, progress=False
    )
    assert rule.summary()["nmac_count"][0] <= hold.summary()["nmac_count"][0]
    assert rule.summary()["completed_fraction"][0] == 1.0
