"""The per-aircraft SB3 VecEnv (make_agent_vec_env): shapes, SB3's VecEnv conventions
(same-step row restarts, terminal observations, TimeLimit.truncated, seeds), per-aircraft
episodes and empty slots against the plain vector env, determinism, staggering, stage stacks,
and a short stock PPO("MlpPolicy") run."""

from __future__ import annotations

import doctest

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecCheckNan

import uas_sep_env.adapters.sb3_agents as agents_module
from uas_sep_env.adapters.sb3 import AgentVecEnv, make_agent_vec_env
from uas_sep_env.agent_observation import ObservationScale, agent_rows
from uas_sep_env.scenario import Route, Scenario
from uas_sep_env.stages import make_filter, make_threat
from uas_sep_env.stages.vector import VectorStageWrapper

# Two crossing 1 km routes, two flights each; random speeds sometimes hit the time limit.
SHORT = Scenario(name="short", routes=(Route("we", ((-500.0, 0.0), (500.0, 0.0)), 2),
                                       Route("sn", ((0.0, -500.0), (0.0, 500.0)), 2)),
                 spawn_window_s=40.0, min_spawn_spacing_m=150.0, time_limit_s=110)


def stages() -> tuple:
    return (make_threat("adversarial", 0.5), make_filter("action", 0.7))


@pytest.fixture
def one_thread():  # type: ignore[no-untyped-def]
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def test_shapes_spaces_and_observations_in_the_space() -> None:
    env = make_agent_vec_env(3, seed=0, stages=stages(), scenario=SHORT)
    assert env.num_envs == 3 * 4 and env.num_rows == 3 and env.num_slots == 4
    assert env.observation_space.shape == (44,) and env.observation_space.dtype == np.float32
    assert env.action_space == gym.spaces.Discrete(3)
    obs = env.reset()
    assert obs.shape == (12, 44) and obs.dtype == np.float32
    rng = np.random.default_rng(0)
    for _ in range(150):
        obs, reward, done, infos = env.step(rng.integers(0, 3, env.num_envs))
        assert obs.shape == (12, 44) and reward.shape == (12,) and reward.dtype == np.float32
        assert done.shape == (12,) and done.dtype == bool and len(infos) == 12
        assert all(env.observation_space.contains(row) for row in obs)
        for i in np.flatnonzero(done):
            assert env.observation_space.contains(infos[i]["terminal_observation"])


def test_the_scale_is_frozen_whatever_the_stack() -> None:
    nominal = make_agent_vec_env(1, scenario=SHORT)
    degraded = make_agent_vec_env(1, stages=(make_threat("uniform", 1.0),), scenario=SHORT)
    assert degraded.layout.scale()[4] > nominal.layout.scale()[4]  # layout.scale() widens with R ...
    assert nominal.scale == degraded.scale == ObservationScale()   # ... the agent scale does not
    assert np.all(degraded.observation_space.high >= nominal.observation_space.high)  # honest bounds


class Replay:
    """The plain vector env under the same stack, stepped with the same codes, restarted by hand:
    what each sub-env of AgentVecEnv must report, derived from first principles."""

    def __init__(self, rows: int, seed: int) -> None:
        envs = gym.make_vec("UASSep-v0", num_envs=rows, vectorization_mode="vector_entry_point",
                            autoreset_mode=AutoresetMode.DISABLED, scenario=SHORT)
        for stage in stages():
            envs = VectorStageWrapper(envs, stage)
        self.envs = envs
        self.raw, _ = envs.reset(seed=seed)
        self.layout = envs.unwrapped.layout

    def step(self, codes: np.ndarray) -> tuple:
        before = self.raw["active"].astype(bool)
        raw, _, terminated, truncated, info = self.envs.step(codes)
        final, flying = raw["observation"].copy(), raw["active"].astype(bool)
        ended = terminated | truncated
        if ended.any():
            first, _ = self.envs.reset(options={"reset_mask": ended})
            raw = {k: np.where(ended.reshape(-1, *([1] * (v.ndim - 1))), first[k], v) for k, v in raw.items()}
        self.raw = raw
        return before, flying, final, raw, info, terminated, truncated


def test_per_aircraft_episodes_and_empty_slots_against_the_vector_env() -> None:
    env = make_agent_vec_env(2, seed=5, stages=stages(), stagger=False, scenario=SHORT)
    replay = Replay(2, seed=5)
    scale = ObservationScale()
    obs = env.reset()
    np.testing.assert_array_equal(obs, agent_rows(replay.raw["observation"], replay.layout, "world", scale)
                                  .reshape(8, 44))
    rng = np.random.default_rng(1)
    seen = {"arrival": 0, "time_limit": 0, "empty": 0, "row_end": 0}
    for _ in range(400):
        codes = rng.integers(0, 3, env.num_envs)
        obs, reward, done, infos = env.step(codes)
        before, flying, final, raw, info, terminated, truncated = replay.step(codes.reshape(2, 4))
        np.testing.assert_array_equal(obs, agent_rows(raw["observation"], replay.layout, "world", scale)
                                      .reshape(8, 44))
        np.testing.assert_array_equal(reward, info["agent_rewards"].reshape(-1).astype(np.float32))
        for i in range(env.num_envs):
            b, k = divmod(i, 4)
            acted, arrived = bool(before[b, k]), bool(before[b, k] and not flying[b, k])
            assert infos[i]["acted"] == acted and infos[i]["arrived"] == arrived
            assert infos[i]["cost"] == info["agent_costs"][b, k]
            expected_done = (not acted) or arrived or bool(terminated[b] or truncated[b])
            assert bool(done[i]) == expected_done
            time_limit = acted and not arrived and bool(truncated[b])
            assert infos[i]["TimeLimit.truncated"] == time_limit
            if done[i]:
                np.testing.assert_array_equal(infos[i]["terminal_observation"], agent_rows(
                    final[b, k], replay.layout, "world", scale))
            if not acted:  # an empty slot: zero row, zero reward, its own one-step episode
                assert reward[i] == 0.0 and "episode" not in infos[i]
                seen["empty"] += 1
            elif arrived:
                assert "episode" in infos[i] and not np.any(infos[i]["terminal_observation"])
                seen["arrival"] += 1
            elif time_limit:
                assert "episode" in infos[i] and np.any(infos[i]["terminal_observation"])
                seen["time_limit"] += 1
        if (terminated | truncated).any():
            b = int(np.flatnonzero(terminated | truncated)[0])
            assert infos[4 * b]["episode_stats"]["nmac_count"] >= 0
            seen["row_end"] += 1
    assert all(v > 0 for v in seen.values()), seen


def test_episode_infos_hold_each_flights_return_and_length() -> None:
    env = make_agent_vec_env(2, seed=3, stagger=False, scenario=SHORT)
    env.reset()
    returns, lengths = np.zeros(env.num_envs), np.zeros(env.num_envs, dtype=int)
    rng = np.random.default_rng(2)
    checked = 0
    for _ in range(300):
        obs, reward, done, infos = env.step(rng.integers(0, 3, env.num_envs))
        for i, row in enumerate(infos):
            if row["acted"]:
                returns[i] += reward[i]
                lengths[i] += 1
            if done[i]:
                if row["acted"]:
                    assert row["episode"]["l"] == lengths[i]
                    assert row["episode"]["r"] == pytest.approx(returns[i], abs=1e-5)
                    checked += 1
                returns[i], lengths[i] = 0.0, 0
    assert checked > 5


def rollout(env: AgentVecEnv, steps: int, seed: int = 0) -> list:
    rng = np.random.default_rng(seed)
    out = [env.reset()]
    for _ in range(steps):
        obs, reward, done, infos = env.step(rng.integers(0, 3, env.num_envs))
        out.append((obs, reward, done, [i.get("TimeLimit.truncated") for i in infos]))
    return out


@pytest.mark.parametrize("stagger", [False, True])
def test_same_seed_same_run_and_other_seeds_differ(stagger: bool) -> None:
    def make(seed: int) -> AgentVecEnv:
        return make_agent_vec_env(3, seed=seed, stages=stages(), stagger=stagger, scenario=SHORT)

    a, b, c = rollout(make(7), 120), rollout(make(7), 120), rollout(make(8), 120)
    for x, y in zip(a[1:], b[1:], strict=True):
        for u, v in zip(x, y, strict=True):
            np.testing.assert_array_equal(np.asarray(u), np.asarray(v))
    np.testing.assert_array_equal(a[0], b[0])
    differ = [not np.array_equal(x[0], y[0]) for x, y in zip(a[1:], c[1:], strict=True)]
    assert not np.array_equal(a[0], c[0]) or any(differ)


def test_seed_gives_each_slot_its_rows_seed_used_once() -> None:
    env = make_agent_vec_env(3, stagger=False, scenario=SHORT)
    assert env.seed(10) == [10] * 4 + [11] * 4 + [12] * 4
    first = env.reset()
    second = env.reset()  # the seed was used once: the rows' streams continue
    env.seed(10)
    np.testing.assert_array_equal(env.reset(), first)
    assert env.num_envs == len(second)
    np.testing.assert_array_equal(env.reset(seed=10), first)  # SuperSuit's reset(seed=...) style
    with pytest.raises(ValueError, match="seed"):
        env.seed(2**32 - 2)
    with pytest.raises(TypeError, match="seed"):
        env.seed("1")  # type: ignore[arg-type]


def test_stagger_puts_rows_at_different_phases() -> None:
    flat = make_agent_vec_env(4, seed=0, stagger=False, scenario=SHORT)
    staggered = make_agent_vec_env(4, seed=0, stagger=True, scenario=SHORT)
    flat.reset()
    staggered.reset()
    times = staggered.venv.unwrapped.airspace.time_s.numpy()
    assert np.all(flat.venv.unwrapped.airspace.time_s.numpy() == 0)
    period = staggered._phase_period()
    np.testing.assert_array_equal(np.sort(times), np.arange(4) * period // 4)


@pytest.mark.usefixtures("one_thread")
def test_stock_ppo_learns_under_vec_check_nan_and_its_seed_replays() -> None:
    def train() -> list[torch.Tensor]:
        env = VecCheckNan(make_agent_vec_env(2, stages=stages(), scenario=SHORT), raise_exception=True)
        model = PPO("MlpPolicy", env, n_steps=32, batch_size=64, n_epochs=2, seed=3, device="cpu")
        model.learn(total_timesteps=2 * env.num_envs * 32)
        assert len(model.ep_info_buffer) > 0  # flights ended and reached SB3's logger
        return [p.detach().clone() for p in model.policy.parameters()]

    for x, y in zip(train(), train(), strict=True):
        torch.testing.assert_close(x, y, rtol=0, atol=0)


def test_attributes_and_wrapping() -> None:
    from stable_baselines3.common.monitor import Monitor

    env = make_agent_vec_env(2, scenario=SHORT, frame="ownship")
    assert env.get_attr("frame") == ["ownship"] * 8
    assert env.get_attr("layout", [0])[0].size == 44
    assert env.env_is_wrapped(Monitor) == [True] * 8
    env.set_attr("marker", 1)
    assert env.get_attr("marker", [3]) == [1]
    with pytest.raises(ValueError, match="every sub-env"):
        env.set_attr("marker", 2, indices=[0])
    with pytest.raises(AttributeError):
        env.get_attr("no_such_thing")
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.ones(env.num_envs, dtype=np.int64))
    assert env.description()["frame"] == "ownship"


def test_construction_and_step_errors() -> None:
    with pytest.raises(ValueError, match="num_rows"):
        make_agent_vec_env(0)
    with pytest.raises(TypeError, match="stages"):
        make_agent_vec_env(1, stages=make_threat("adversarial", 0.5))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="frame"):
        make_agent_vec_env(1, frame="body")
    with pytest.raises(ValueError, match="autoreset"):
        AgentVecEnv(gym.make_vec("UASSep-v0", num_envs=1, vectorization_mode="vector_entry_point"))
    with pytest.raises(TypeError, match="vector_env"):
        AgentVecEnv(gym.make("UASSep-v0"))  # type: ignore[arg-type]
    env = make_agent_vec_env(1, scenario=SHORT)
    env.reset()
    with pytest.raises(ValueError, match="one code per sub-env"):
        env.step(np.ones(3, dtype=np.int64))
    with pytest.raises(ValueError):
        env.step(np.full(env.num_envs, 3, dtype=np.int64))


def test_docstring_example() -> None:
    result = doctest.testmod(agents_module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
