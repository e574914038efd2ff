"""SuperSuit and SB3 on the PettingZoo env (uas_sep_env.adapters.supersuit): every slot always present,
each slot's episodes are its flights (ended by arrival or time limit, started afresh at the
next spawn), padding between them, SB3 seeding through SuperSuit's ConcatVecEnv."""

from __future__ import annotations

import doctest
import warnings

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("supersuit")
ss = pytest.importorskip("supersuit")
from pettingzoo.test import parallel_api_test  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.vec_env import VecMonitor  # noqa: E402

import uas_sep_env.adapters.supersuit as ss_module  # noqa: E402
from uas_sep_env.adapters.pettingzoo import agent_name, parallel_env  # noqa: E402
from uas_sep_env.adapters.supersuit import SeededSB3VecEnv, markov_agents  # noqa: E402
from uas_sep_env.scenario import Scenario  # noqa: E402


def flights(scenario: Scenario, seed: int, episodes: int) -> list[dict[int, tuple[float, int]]]:
    """Per episode, each slot's flight under hold: (return, steps flown), from UASSep-v0."""
    env = gym.make("UASSep-v0", scenario=scenario)
    out = []
    env.reset(seed=seed)
    for _ in range(episodes):
        n = env.action_space.shape[0]
        returns, lengths = np.zeros(n), np.zeros(n, dtype=int)
        while True:
            *_, terminated, truncated, info = env.step(np.ones(n, dtype=np.int64))
            returns += info["agent_rewards"]
            lengths += info["acted"]
            if terminated or truncated:
                break
        out.append({i: (returns[i], int(lengths[i])) for i in range(n) if lengths[i]})
        env.reset()
    return out


def test_every_agent_is_always_present_and_padding_is_zero(tiny_scenario: Scenario) -> None:
    env = markov_agents(parallel_env(scenario=tiny_scenario))
    inner = env.env
    observations, _ = env.reset(seed=3)
    steps = 0
    while env.agents:
        assert env.agents == env.possible_agents and set(observations) == set(env.possible_agents)
        flying = set(inner.agents)
        for agent, row in observations.items():
            assert row.shape == (44,) and (agent in flying or not row.any())
        observations, rewards, terminations, truncations, infos = env.step({a: 1 for a in env.agents})
        assert set(rewards) == set(terminations) == set(truncations) == set(infos) == set(env.possible_agents)
        for agent in env.possible_agents:
            if agent not in flying:
                assert rewards[agent] == 0.0 and not truncations[agent]
        steps += 1
    assert steps > 50 and inner.agents == []


def test_per_agent_episodes_are_the_flights(tiny_scenario: Scenario) -> None:
    """Done exactly when a slot's flight spawns (its padding ends), when it arrives, and with
    the episode; ``infos[agent]["episode"]`` at each arrival is that flight's return and length."""
    reference = flights(tiny_scenario, seed=5, episodes=1)[0]
    env = markov_agents(parallel_env(scenario=tiny_scenario))
    env.reset(seed=5)
    inner = env.env
    present_at_reset = set(inner.agents)
    dones: dict[str, list[str]] = {a: [] for a in env.possible_agents}
    seen = {}
    last_arrivals: set[str] = set()
    while env.agents:
        before = set(inner.agents)
        _, _, terminations, truncations, infos = env.step({a: 1 for a in env.agents})
        for agent in env.possible_agents:
            joined = agent in inner.agents and agent not in before
            arrived = agent in before and agent not in inner.agents
            if terminations[agent] or truncations[agent]:
                dones[agent].append("join" if joined else "arrival" if arrived else "end")
            else:
                assert not joined and not arrived
            if "episode" in infos[agent]:
                assert arrived
                seen[agent] = (infos[agent]["episode"]["r"], infos[agent]["episode"]["l"])
        last_arrivals = {a for a in before if a not in inner.agents}
    for agent in env.possible_agents:
        # The last arrivals end the episode too: one done for both.
        expected = ([] if agent in present_at_reset else ["join"]) + ["arrival"] + \
            ([] if agent in last_arrivals else ["end"])
        assert dones[agent] == expected, agent
    assert set(seen) == {agent_name(i) for i in reference}
    for i, (ret, length) in reference.items():
        assert seen[agent_name(i)][1] == length
        assert seen[agent_name(i)][0] == pytest.approx(ret, abs=1e-4)


def test_through_supersuit_a_slots_next_spawn_starts_a_fresh_episode(tiny_scenario: Scenario) -> None:
    """Two episodes through pettingzoo_env_to_vec_env_v1 (its autoreset) under SB3's VecMonitor:
    each flight is one monitored episode whose return and length restart at its spawn."""
    reference = flights(tiny_scenario, seed=8, episodes=2)
    venv = VecMonitor(SeededSB3VecEnv(ss.concat_vec_envs_v1(
        ss.pettingzoo_env_to_vec_env_v1(markov_agents(parallel_env(scenario=tiny_scenario))), 1,
        base_class="gymnasium")))
    venv.seed(8)
    venv.reset()
    monitored: list[dict[int, list[tuple[float, int]]]] = [{i: [] for i in range(6)} for _ in range(2)]
    episode = 0
    while episode < 2:
        _, _, dones, infos = venv.step(np.ones(6, dtype=np.int64))
        for i in np.flatnonzero(dones):
            monitored[episode][int(i)].append((infos[i]["episode"]["r"], infos[i]["episode"]["l"]))
        if dones.all():
            assert all("terminal_observation" in info for info in infos)
            episode += 1
    for got, want in zip(monitored, reference, strict=True):
        assert set(want) == set(range(6))
        for i, episodes in got.items():
            ret, length = want[i]
            matches = [e for e in episodes if e[1] == length and e[0] == pytest.approx(ret, abs=1e-4)]
            assert len(matches) == 1, (i, episodes, want[i])  # the flight, counted from its spawn
            assert all(e[0] == 0.0 for e in episodes if e not in matches)  # padding returns 0
            assert len(episodes) <= 3  # padding before, the flight, padding after


def test_time_limit_truncation_reaches_sb3_with_its_terminal_observation(tiny_scenario: Scenario) -> None:
    short = Scenario(name="short", routes=tiny_scenario.routes, spawn_window_s=120.0,
                     min_spawn_spacing_m=150.0, time_limit_s=150)
    venv = SeededSB3VecEnv(ss.concat_vec_envs_v1(
        ss.pettingzoo_env_to_vec_env_v1(markov_agents(parallel_env(scenario=short))), 1, base_class="gymnasium"))
    venv.seed(0)
    venv.reset()
    while True:
        _, _, dones, infos = venv.step(np.ones(6, dtype=np.int64))
        if dones.all():
            break
    flying = [i for i in range(6) if infos[i].get("TimeLimit.truncated")]
    assert flying and all(infos[i]["terminal_observation"].any() for i in flying)
    assert all(not infos[i]["terminal_observation"].any() for i in range(6) if i not in flying)


def test_seeding_sb3_replays_the_parallel_env_seeded_seed_plus_copy() -> None:
    def first(seed: int) -> np.ndarray:
        venv = SeededSB3VecEnv(ss.concat_vec_envs_v1(
            ss.pettingzoo_env_to_vec_env_v1(markov_agents(parallel_env())), 2, base_class="gymnasium"))
        assert venv.seed(seed) == [seed] * 65 + [seed + 1] * 65
        observations = venv.reset()
        for _ in range(30):
            observations, *_ = venv.step(np.ones(130, dtype=np.int64))
        return observations

    a, b = first(7), first(7)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, first(8))
    for copy in (0, 1):
        env = markov_agents(parallel_env())
        env.reset(seed=7 + copy)
        for _ in range(30):
            observations, *_ = env.step({a: 1 for a in env.agents})
        np.testing.assert_array_equal(a[65 * copy:65 * (copy + 1)], np.stack(list(observations.values())))
    with pytest.raises(ValueError, match="seed"):
        SeededSB3VecEnv(ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(markov_agents(parallel_env())), 1,
                                              base_class="gymnasium")).seed(-1)


def test_ppo_with_a_seed_learns_on_the_supersuit_stack(tiny_scenario: Scenario) -> None:
    import torch

    torch.set_num_threads(1)
    venv = SeededSB3VecEnv(ss.concat_vec_envs_v1(
        ss.pettingzoo_env_to_vec_env_v1(markov_agents(parallel_env(scenario=tiny_scenario,
                                                                   scale_observations=True))),
        2, base_class="gymnasium"))
    model = PPO("MlpPolicy", venv, n_steps=128, batch_size=256, n_epochs=1, seed=0)  # SuperSuit's adapter raises
    model.learn(total_timesteps=2 * 128 * 12)
    assert len(model.ep_info_buffer) > 0  # flights ended and reached SB3's logger
    assert all(info["l"] > 1 for info in model.ep_info_buffer)  # flights, not padding


def test_the_markov_view_is_not_a_pettingzoo_conformant_env(tiny_scenario: Scenario) -> None:
    """Documented: PettingZoo's checker forbids what SuperSuit needs (a terminated agent kept)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(AssertionError):
            parallel_api_test(markov_agents(parallel_env(scenario=tiny_scenario)), num_cycles=1000)


def test_bad_arguments() -> None:
    with pytest.raises(TypeError, match="ParallelEnv"):
        markov_agents(gym.make("UASSep-v0"))  # type: ignore[arg-type]


def test_docstring_example() -> None:
    result = doctest.testmod(ss_module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
