"""The PettingZoo adapter: PettingZoo's own checkers in both agent modes, live agents are the
flying aircraft, per-agent entries equal the Gymnasium env's rows, stages apply, bad input."""

from __future__ import annotations

import doctest
import warnings

import gymnasium as gym
import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test
from pettingzoo.utils.conversions import parallel_to_aec

import uas_sep_env.adapters.pettingzoo as pz_module
from uas_sep_env.adapters.pettingzoo import agent_name, parallel_env
from uas_sep_env.scenario import Route, Scenario
from uas_sep_env.stages import make_filter, make_threat
from uas_sep_env.stages.gym import StageWrapper

# One route, three flights over a long window: the airspace empties between flights.
GAPPY = Scenario(name="gappy", routes=(Route("a", ((0.0, 0.0), (600.0, 0.0)), 3),),
                 spawn_window_s=600.0, min_spawn_spacing_m=150.0, time_limit_s=900)


def stack() -> tuple:
    return (make_threat("adversarial", 0.5), make_filter("action", 0.7))


def gym_stack(stages: tuple, **kwargs) -> gym.Env:  # type: ignore[no-untyped-def]
    env = gym.make("UASSep-v0", **kwargs)
    for stage in stages:
        env = StageWrapper(env, stage)
    return env


def checked_parallel_api_test(env, num_cycles: int) -> None:  # type: ignore[no-untyped-def]
    """PettingZoo's checker, whose complaints are warnings: none allowed."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(env, num_cycles=num_cycles)
    assert [str(w.message) for w in caught] == []


# ---------------------------------------------------------------------- PettingZoo's checkers
@pytest.mark.parametrize("fixed", [False, True], ids=["live", "fixed"])
def test_parallel_api_test_full_episodes_with_stages(tiny_scenario: Scenario, fixed: bool) -> None:
    env = parallel_env(stages=stack(), fixed_agents=fixed, scenario=tiny_scenario)
    checked_parallel_api_test(env, num_cycles=1000)  # tiny episodes end well before 1000 steps
    assert env.agents == []  # the checker ran to the end of the episode


@pytest.mark.parametrize("fixed", [False, True], ids=["live", "fixed"])
def test_parallel_api_test_default_scenario(fixed: bool) -> None:
    checked_parallel_api_test(parallel_env(fixed_agents=fixed, stages=stack()), num_cycles=40)


@pytest.mark.parametrize("fixed", [False, True], ids=["live", "fixed"])
def test_parallel_api_test_across_an_empty_airspace(fixed: bool) -> None:
    checked_parallel_api_test(parallel_env(fixed_agents=fixed, scenario=GAPPY), num_cycles=1000)


@pytest.mark.parametrize("fixed", [False, True], ids=["live", "fixed"])
def test_parallel_seed_test(tiny_scenario: Scenario, fixed: bool) -> None:
    parallel_seed_test(lambda: parallel_env(stages=stack(), fixed_agents=fixed, scenario=tiny_scenario),
                       num_cycles=200)


@pytest.mark.parametrize("fixed", [False, True], ids=["live", "fixed"])
def test_aec_conversion_passes_the_aec_api_test(tiny_scenario: Scenario, fixed: bool) -> None:
    env = parallel_to_aec(parallel_env(stages=stack(), fixed_agents=fixed, scenario=tiny_scenario))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        api_test(env, num_cycles=2000)
    # Its one remark: rows of aircraft not flying (arrived, or not yet spawned) are zeros.
    assert {str(w.message) for w in caught} <= {"Observation numpy array is all zeros."}


# ---------------------------------------------------------------------- live agents
def test_live_agents_are_exactly_the_flying_aircraft() -> None:
    env = parallel_env(scenario=GAPPY)
    reference = gym.make("UASSep-v0", scenario=GAPPY)
    _, infos = env.reset(seed=2)
    obs, info = reference.reset(seed=2)
    seen: set[str] = set()
    jumps = 0
    while env.agents:
        assert set(env.agents) == {agent_name(i) for i in np.flatnonzero(obs["active"])}
        seen |= set(env.agents)
        actions = {a: 1 for a in env.agents}
        before = set(env.agents)
        _, _, terminations, truncations, infos = env.step(actions)
        obs, _, terminated, truncated, info = reference.step(np.ones(3, dtype=np.int64))
        clock = max(i["time_s"] for i in infos.values())
        while info["time_s"] < clock:  # the adapter skipped an empty airspace
            jumps += 1
            assert not obs["active"].any()
            obs, _, terminated, truncated, info = reference.step(np.ones(3, dtype=np.int64))
        # The step's dicts cover the agents before it and the ones that joined.
        assert set(terminations) == before | set(env.agents)
        for agent, done in terminations.items():
            assert done == (agent in before and agent not in env.agents and not truncations[agent])
    assert terminated and jumps > 0 and seen == set(env.possible_agents)


def test_a_step_of_a_finished_episode_raises(tiny_scenario: Scenario) -> None:
    env = parallel_env(scenario=tiny_scenario)
    with pytest.raises(gym.error.ResetNeeded):
        env.step({})
    env.reset(seed=0)
    while env.agents:
        _, _, _, _, infos = env.step({a: 1 for a in env.agents})
    stats = {i["episode_stats"]["nmac_count"] for i in infos.values()}
    assert len(stats) == 1
    with pytest.raises(gym.error.ResetNeeded):
        env.step({})


# ---------------------------------------------------------------------- equality with UASSep-v0
@pytest.mark.parametrize("fixed", [False, True], ids=["live", "fixed"])
def test_per_agent_entries_equal_the_gym_rows(tiny_scenario: Scenario, fixed: bool) -> None:
    env = parallel_env(stages=stack(), fixed_agents=fixed, scenario=tiny_scenario)
    reference = gym_stack(stack(), scenario=tiny_scenario)
    rng = np.random.default_rng(0)
    observations, infos = env.reset(seed=5)
    obs, info = reference.reset(seed=5)
    n = reference.action_space.shape[0]
    compared = 0
    while env.agents:
        for agent, row in observations.items():
            np.testing.assert_array_equal(row, obs["observation"][int(agent[4:])])
        codes = rng.integers(0, 3, size=n)
        actions = {a: int(codes[int(a[4:])]) for a in env.agents}
        observations, rewards, terminations, truncations, infos = env.step(actions)
        if not fixed:
            codes[~obs["active"].astype(bool)] = 1  # the adapter holds the slots it has no agent for
        obs, reward, terminated, truncated, info = reference.step(codes)
        assert reward == pytest.approx(sum(rewards.values()), abs=1e-4)
        if rewards:
            clock = max(i["time_s"] for i in infos.values())
            while info["time_s"] < clock:  # live mode crossed an empty airspace
                obs, _, terminated, truncated, info = reference.step(np.ones(n, dtype=np.int64))
        for agent in rewards:
            i = int(agent[4:])
            assert rewards[agent] == float(info["agent_rewards"][i])
            assert infos[agent]["cost"] == float(info["agent_costs"][i])
            assert infos[agent]["nearest_separation_m"] == float(info["nearest_separation_m"][i])
            np.testing.assert_array_equal(infos[agent]["intruder_ids"], info["intruder_ids"][i])
            assert infos[agent]["cbf"]["filtered_action"] == info["cbf"]["filtered_action"][i]
            assert terminations[agent] == (bool(terminated) or bool(info["arrived"][i]))  # both modes
            compared += 1
        if not env.agents:
            assert terminated or truncated
            assert all(i["episode_stats"] == info["episode_stats"] for i in infos.values())
    assert compared > 100


def test_same_seed_same_traffic_as_gym() -> None:
    env = parallel_env()
    observations, _ = env.reset(seed=11)
    obs, _ = gym.make("UASSep-v0").reset(seed=11)
    assert env.agents == [agent_name(i) for i in np.flatnonzero(obs["active"])]
    for agent in env.agents:
        np.testing.assert_array_equal(observations[agent], obs["observation"][int(agent[4:])])
    for _ in range(30):
        observations, *_ = env.step({a: 1 for a in env.agents})
    again, _ = env.reset(seed=11)
    assert again.keys() == set(env.agents) and len(again) < len(observations)
    for agent in again:
        np.testing.assert_array_equal(again[agent], obs["observation"][int(agent[4:])])


def test_seeded_spaces_replay_sampled_actions() -> None:
    env = parallel_env()
    env.reset(seed=3)
    first = [env.action_space(a).sample() for a in env.possible_agents]
    env.reset(seed=3)
    assert [env.action_space(a).sample() for a in env.possible_agents] == first
    assert len(set(first)) > 1  # agents have their own streams


# ---------------------------------------------------------------------- stages
def test_a_stage_stack_applies() -> None:
    clean = parallel_env()
    degraded = parallel_env(stages=(make_threat("adversarial", 1.0),))
    widened = degraded.observation_space("uav_0")
    assert np.all(widened.low <= clean.observation_space("uav_0").low)
    assert np.any(widened.high > clean.observation_space("uav_0").high)
    reference = gym_stack((make_threat("adversarial", 1.0),))
    assert np.array_equal(widened.high, reference.observation_space["observation"].high[0])
    o_clean, _ = clean.reset(seed=0)
    o_degraded, _ = degraded.reset(seed=0)
    obs, _ = reference.reset(seed=0)
    differs = False
    for _ in range(300):
        actions = {a: 1 for a in clean.agents}
        o_clean, *_ = clean.step(actions)
        o_degraded, *_ = degraded.step(actions)
        obs, *_ = reference.step(np.ones(65, dtype=np.int64))
        assert o_clean.keys() == o_degraded.keys()  # same traffic
        for agent, row in o_degraded.items():
            np.testing.assert_array_equal(row, obs["observation"][int(agent[4:])])
            assert degraded.observation_space(agent).contains(row)
            differs |= not np.array_equal(row, o_clean[agent])
    assert differs


def test_an_action_filter_filters_the_joint_action() -> None:
    env = parallel_env(stages=(make_filter("action", 0.7),))
    env.reset(seed=0)
    overridden = 0
    for _ in range(400):
        _, _, _, _, infos = env.step({a: 2 for a in env.agents})  # everyone accelerates
        for info in infos.values():
            report = info["cbf"]
            if not info["acted"]:  # joined this step: it had no agent, so no code to fly
                assert report["nominal_action"] == 1 and not report["overridden"]
                continue
            assert report["nominal_action"] == 2
            assert report["overridden"] == (report["filtered_action"] != 2)
            overridden += report["overridden"]
    assert overridden > 0


# ---------------------------------------------------------------------- fixed agents
def test_fixed_agents_are_present_from_reset_until_arrival_and_inactive_ones_ignored(
        tiny_scenario: Scenario) -> None:
    runs = []
    for inactive_code in (0, 2):
        env = parallel_env(fixed_agents=True, scenario=tiny_scenario)
        observations, infos = env.reset(seed=1)
        assert env.agents == env.possible_agents
        arrived: set[str] = set()
        trace = []
        while env.agents:
            assert env.agents == [a for a in env.possible_agents if a not in arrived]
            for agent, row in observations.items():
                if not infos[agent]["active"]:
                    assert not row.any()
            actions = {a: (1 if infos[a]["active"] else inactive_code) for a in env.agents}
            observations, rewards, terminations, _, infos = env.step(actions)
            arrived |= {a for a, done in terminations.items() if done}
            trace.append(sorted((a, observations[a].tobytes(), rewards[a]) for a in observations))
            for agent in observations:
                if not infos[agent]["acted"]:
                    assert rewards[agent] == 0.0
        assert arrived == set(env.possible_agents)  # the tiny scenario ends with every arrival
        runs.append(trace)
    assert runs[0] == runs[1]


@pytest.mark.parametrize("ending", ["arrivals", "time limit"])
def test_fixed_mode_an_arrival_terminates_exactly_that_agent(tiny_scenario: Scenario, ending: str) -> None:
    scenario = tiny_scenario if ending == "arrivals" else Scenario(
        name="short", routes=tiny_scenario.routes, spawn_window_s=120.0, min_spawn_spacing_m=150.0,
        time_limit_s=150)  # some flights arrive, the others are cut off
    env = parallel_env(fixed_agents=True, scenario=scenario)
    reference = gym.make("UASSep-v0", scenario=scenario)
    env.reset(seed=4)
    reference.reset(seed=4)
    rng = np.random.default_rng(1)
    ended_by_arrival: set[str] = set()
    while env.agents:
        before = list(env.agents)
        codes = rng.integers(0, 3, size=6)
        _, rewards, terminations, truncations, infos = env.step({a: int(codes[int(a[4:])]) for a in before})
        _, _, terminated, truncated, info = reference.step(codes)
        arrivals = {agent_name(i) for i in np.flatnonzero(info["arrived"])}
        assert set(terminations) == set(before)  # the step's dicts: the agents that were present
        assert {a for a, done in terminations.items() if done} == arrivals  # exactly the arriving ones
        assert all(infos[a]["arrived"] and not truncations[a] for a in arrivals)
        if truncated:
            assert {a for a, cut in truncations.items() if cut} == set(before) - arrivals
        else:
            assert not any(truncations.values())
        assert env.agents == ([] if terminated or truncated else [a for a in before if a not in arrivals])
        ended_by_arrival |= arrivals
    assert terminated == (ending == "arrivals") and truncated == (ending == "time limit")
    if ending == "arrivals":
        assert ended_by_arrival == set(env.possible_agents)
    else:
        assert 0 < len(ended_by_arrival) < 6


def test_fixed_mode_the_slots_next_flight_is_a_fresh_episode(tiny_scenario: Scenario) -> None:
    """A slot flies once per episode; its next flight is the next episode's, where the agent
    is back from reset (PettingZoo revives no agent within an episode)."""
    env = parallel_env(fixed_agents=True, scenario=tiny_scenario)
    for seed in (0, 1):
        env.reset(seed=seed)
        assert env.agents == env.possible_agents
        terminated_once: set[str] = set()
        while env.agents:
            _, _, terminations, truncations, _ = env.step({a: 1 for a in env.agents})
            assert not terminated_once & set(terminations)  # a terminated agent never steps again
            terminated_once |= {a for a in terminations if terminations[a] or truncations[a]}
        assert terminated_once == set(env.possible_agents)


@pytest.mark.parametrize("fixed", [False, True], ids=["live", "fixed"])
def test_scaled_observations_are_the_rows_divided_by_the_frozen_scale(fixed: bool) -> None:
    from uas_sep_env.agent_observation import ObservationScale

    stages = (make_threat("adversarial", 0.5),)
    scaled = parallel_env(stages=stages, fixed_agents=fixed, scale_observations=True)
    physical = parallel_env(stages=stages, fixed_agents=fixed)
    nominal = parallel_env(fixed_agents=fixed, scale_observations=True)
    space = scaled.observation_space("uav_0")
    a, _ = scaled.reset(seed=2)
    b, _ = physical.reset(seed=2)
    scale = ObservationScale().vector(physical.layout)
    # the frozen scale does not move with the stack (layout.scale() widens under R = 0.5)
    assert not np.array_equal(physical.layout.scale(), nominal.layout.scale())
    np.testing.assert_array_equal(space.high, physical.observation_space("uav_0").high / scale)
    for _ in range(120):
        a, *_ = scaled.step({x: 1 for x in scaled.agents})
        b, *_ = physical.step({x: 1 for x in physical.agents})
    assert a.keys() == b.keys() and any(row.any() for row in a.values())
    for agent in a:
        np.testing.assert_allclose(a[agent], b[agent] / scale, rtol=1e-6)
        assert space.contains(a[agent])


# ---------------------------------------------------------------------- bad input
@pytest.fixture
def live() -> pz_module.UASSepParallelEnv:
    env = parallel_env(scenario=GAPPY)
    env.reset(seed=2)
    return env


def test_unknown_absent_and_missing_agents(live: pz_module.UASSepParallelEnv) -> None:
    assert live.agents == ["uav_0"]
    with pytest.raises(ValueError, match="unknown agent 'uav_99'"):
        live.step({"uav_0": 1, "uav_99": 1})
    with pytest.raises(ValueError, match="'uav_1', which is not in env.agents"):
        live.step({"uav_0": 1, "uav_1": 1})
    with pytest.raises(ValueError, match="missing"):
        live.step({})
    with pytest.raises(TypeError, match="dict"):
        live.step([1])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unknown agent"):
        live.action_space("drone_0")


@pytest.mark.parametrize("code, error", [(3, ValueError), (-1, ValueError), (1.0, TypeError),
                                         (True, TypeError), (None, TypeError), ("1", TypeError),
                                         (np.array([1, 1]), ValueError)])
def test_bad_codes(live: pz_module.UASSepParallelEnv, code: object, error: type) -> None:
    with pytest.raises(error, match=r"actions\['uav_0'\]"):
        live.step({"uav_0": code})


def test_numpy_codes_are_accepted(live: pz_module.UASSepParallelEnv) -> None:
    live.step({"uav_0": np.int64(2)})
    live.step({"uav_0": np.array(0)})


@pytest.mark.parametrize("stages", [make_threat("adversarial", 0.5), "adversarial", [object()], None])
def test_bad_stages(stages: object) -> None:
    with pytest.raises(TypeError, match="stages"):
        parallel_env(stages=stages)  # type: ignore[arg-type]


@pytest.mark.filterwarnings("ignore:.*render_mode='ansi'")
def test_bad_mode_and_env_arguments() -> None:
    with pytest.raises(TypeError, match="fixed_agents"):
        parallel_env(fixed_agents=1)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="render_mode"):
        parallel_env(render_mode="ansi")
    with pytest.raises(TypeError):
        parallel_env(num_flights=3)


# ---------------------------------------------------------------------- rendering, doctest
def test_render_through_the_single_env(tiny_scenario: Scenario) -> None:
    pytest.importorskip("matplotlib")
    env = parallel_env(render_mode="rgb_array", scenario=tiny_scenario)
    env.reset(seed=0)
    env.step({a: 1 for a in env.agents})
    frame = env.render()
    assert frame is not None and frame.ndim == 3 and frame.shape[2] == 3
    env.close()


def test_docstring_example() -> None:
    result = doctest.testmod(pz_module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
