"""The Stable-Baselines3 adapter: SB3's env checker on the single env, the VecEnv contract
(same-step autoreset, terminal observations, Monitor-style episode infos, seeds), attribute
access, action masks, and short PPO / MaskablePPO runs under the filter stack."""

from __future__ import annotations

import doctest
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode
from sb3_contrib import MaskablePPO
from sb3_contrib.common.maskable.utils import get_action_masks, is_masking_supported
from stable_baselines3 import PPO
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import VecNormalize

import uas_sep_env.adapters.sb3 as sb3_module
from uas_sep_env.adapters.sb3 import SB3VecEnv, make_vec_env, split_info
from uas_sep_env.scenario import Route, Scenario
from uas_sep_env.stages import make_filter, make_threat
from uas_sep_env.stages.gym import StageWrapper
from uas_sep_env.stages.vector import VectorStageWrapper

# Two crossing 1 km routes, two flights each, a time limit that random speeds sometimes hit:
# episodes of about 100 steps under random speeds, ending both ways.
SHORT = Scenario(name="short", routes=(Route("we", ((-500.0, 0.0), (500.0, 0.0)), 2),
                                       Route("sn", ((0.0, -500.0), (0.0, 500.0)), 2)),
                 spawn_window_s=40.0, min_spawn_spacing_m=150.0, time_limit_s=110)


def stages() -> tuple:
    return (make_threat("adversarial", 0.5), make_filter("action", 0.7))


def single(seed_scenario: Scenario) -> gym.Env:
    env = gym.make("UASSep-v0", scenario=seed_scenario)
    for stage in stages():
        env = StageWrapper(env, stage)
    return env


def rollout(env: SB3VecEnv, steps: int, seed: int = 0) -> list:
    rng = np.random.default_rng(seed)
    out = [env.reset()]
    for _ in range(steps):
        out.append(env.step(rng.integers(0, 3, size=env.action_space.shape)[None].repeat(env.num_envs, 0)))
    return out


# ---------------------------------------------------------------------- SB3's checker
def test_sb3_check_env_on_the_single_env_with_a_stage_stack() -> None:
    from uas_sep_env.wrappers import CBFActionFilter, GNSSDegradation, ObservationFilter

    env = CBFActionFilter(ObservationFilter(GNSSDegradation(gym.make("UASSep-v0"), R=0.5), R_max=0.7),
                          R_max=0.7)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, warn=True)
    # The one remark: the (N, F) observation is 2-D (SB3's MultiInputPolicy flattens it).
    assert [str(w.message) for w in caught if "unconventional shape" not in str(w.message)] == []


# ---------------------------------------------------------------------- the VecEnv contract
def test_reset_and_step_shapes() -> None:
    env = make_vec_env(3, seed=0, R=0.5, filter="action")
    obs = env.reset()
    assert set(obs) == {"observation", "active"}
    assert obs["observation"].shape == (3, 65, 44) and obs["observation"].dtype == np.float32
    assert obs["active"].shape == (3, 65) and obs["active"].dtype == np.int8
    assert all(env.observation_space.contains({k: v[i] for k, v in obs.items()}) for i in range(3))
    assert env.action_space == gym.spaces.MultiDiscrete([3] * 65)
    obs, rewards, dones, infos = env.step(np.ones((3, 65), dtype=np.int64))
    assert rewards.shape == (3,) and rewards.dtype == np.float32
    assert dones.shape == (3,) and dones.dtype == np.bool_ and not dones.any()
    assert isinstance(infos, list) and len(infos) == 3
    assert infos[1]["agent_rewards"].shape == (65,) and isinstance(infos[1]["cost"], float)
    assert infos[1]["cbf"]["filtered_action"].shape == (65,) and infos[1]["TimeLimit.truncated"] is False
    assert len(env.reset_infos) == 3 and "intruder_ids" in env.reset_infos[0]


def test_sub_envs_replay_single_envs_through_same_step_autoresets() -> None:
    """Sub-env i == a single UASSep-v0 stack seeded seed + i, then reset() for each next
    episode; the final observation is in infos, the returned one starts the next episode."""
    num_envs, seed = 3, 40
    env = SB3VecEnv(VectorStageWrapper(VectorStageWrapper(
        gym.make_vec("UASSep-v0", num_envs=num_envs, vectorization_mode="vector_entry_point",
                     autoreset_mode=AutoresetMode.DISABLED, scenario=SHORT), stages()[0]), stages()[1]))
    env.seed(seed)
    singles = [single(SHORT) for _ in range(num_envs)]
    obs = env.reset()
    expected = [s.reset(seed=seed + i)[0] for i, s in enumerate(singles)]
    returns, lengths = np.zeros(num_envs), np.zeros(num_envs, dtype=int)
    episodes, truncations = np.zeros(num_envs, dtype=int), 0
    rng = np.random.default_rng(0)
    while episodes.min() < 2:
        for i in range(num_envs):
            for key in obs:
                np.testing.assert_array_equal(obs[key][i], expected[i][key])
        actions = rng.integers(0, 3, size=(num_envs, 4))
        obs, rewards, dones, infos = env.step(actions)
        for i, s in enumerate(singles):
            o, r, terminated, truncated, info = s.step(actions[i])
            assert rewards[i] == pytest.approx(r, abs=1e-5)
            returns[i] += r
            lengths[i] += 1
            assert dones[i] == (terminated or truncated)
            assert infos[i]["TimeLimit.truncated"] == (truncated and not terminated)
            if not dones[i]:
                assert "terminal_observation" not in infos[i] and "episode" not in infos[i]
                expected[i] = o
                continue
            for key in o:
                np.testing.assert_array_equal(infos[i]["terminal_observation"][key], o[key])
            episode = infos[i]["episode"]
            assert episode["r"] == pytest.approx(returns[i], abs=1e-4) and episode["l"] == lengths[i]
            assert episode["nmac_count"] == info["episode_stats"]["nmac_count"]
            assert episode["cost"] == pytest.approx(info["episode_stats"]["episode_cost"])
            assert infos[i]["episode_stats"] == pytest.approx(info["episode_stats"], nan_ok=True)
            assert infos[i]["cbf_episode"] == pytest.approx(info["cbf_episode"], nan_ok=True)
            expected[i] = s.reset()[0]
            returns[i], lengths[i] = 0.0, 0
            episodes[i] += 1
            truncations += bool(truncated)
    assert 0 < truncations < episodes.sum()  # both endings were exercised


def test_same_seed_same_run_and_other_seeds_differ() -> None:
    def trace(seed: int) -> list:
        return rollout(make_vec_env(2, seed=seed, R=0.5, model="contamination", filter="observation",
                                    scenario=SHORT), 150)

    first, again, other = trace(3), trace(3), trace(4)
    for a, b in zip(first[1:], again[1:], strict=True):
        for key in a[0]:
            np.testing.assert_array_equal(a[0][key], b[0][key])
        np.testing.assert_array_equal(a[1], b[1])
        np.testing.assert_array_equal(a[2], b[2])
        for ia, ib in zip(a[3], b[3], strict=True):
            if "episode" in ia:
                assert {k: v for k, v in ia["episode"].items() if k != "t"} == \
                       {k: v for k, v in ib["episode"].items() if k != "t"}
    assert sum(int(s[2].sum()) for s in first[1:]) >= 2  # autoresets happened
    assert any(not np.array_equal(a[0]["observation"], b[0]["observation"])
               for a, b in zip(first[1:], other[1:], strict=True))


def test_seeds_are_used_once_and_per_env_seeds_work() -> None:
    def schedule(env: gym.Env | SB3VecEnv) -> np.ndarray:  # the traffic: every flight's spawn time
        airspace = env.get_attr("airspace")[0] if isinstance(env, SB3VecEnv) else env.unwrapped.airspace
        return airspace.spawn_time_s.numpy().copy()

    env = make_vec_env(2, scenario=SHORT)
    assert env.seed(10) == [10, 11]
    env.reset()
    first = schedule(env)
    assert env._seeds == [None, None]  # used once
    env.reset()
    second = schedule(env)
    for i in range(2):
        reference = gym.make("UASSep-v0", scenario=SHORT)
        reference.reset(seed=10 + i)
        np.testing.assert_array_equal(first[i], schedule(reference)[0])
        reference.reset()  # unseeded: the row's next episode
        np.testing.assert_array_equal(second[i], schedule(reference)[0])
    assert not np.array_equal(first, second)
    env._seeds = [11, 10]  # VecEnv's per-sub-env seed slots (SB3's own seed() fills them in order)
    env.reset()
    np.testing.assert_array_equal(schedule(env), first[::-1])


@pytest.mark.parametrize("seed, error", [(-1, ValueError), (2**32 - 2, ValueError), ("1", TypeError),
                                         (True, TypeError)])
def test_bad_seeds(seed: object, error: type) -> None:
    with pytest.raises(error, match="seed"):
        make_vec_env(4, scenario=SHORT).seed(seed)  # type: ignore[arg-type]


def test_options_must_agree_and_step_needs_a_reset() -> None:
    env = make_vec_env(2, scenario=SHORT)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.ones((2, 4), dtype=np.int64))
    env.set_options([{"a": 1}, {"a": 2}])
    with pytest.raises(ValueError, match="same options"):
        env.reset()
    env.set_options({"reset_mask": np.ones(2, dtype=bool)})
    with pytest.raises(ValueError, match="reset_mask"):
        env.reset()
    env.set_options(None)
    env.reset()
    with pytest.raises(ValueError, match="actions"):
        env.step(np.full((2, 4), 3))


# ---------------------------------------------------------------------- masks
def test_action_masks_follow_the_returned_observation() -> None:
    env = make_vec_env(2, seed=1, R=0.5, filter="action", scenario=SHORT)
    assert is_masking_supported(env)
    obs = env.reset()
    for _ in range(120):
        masks = env.action_masks()
        assert masks.shape == (2, 12) and masks.dtype == np.bool_
        np.testing.assert_array_equal(get_action_masks(env), masks)
        per_slot = masks.reshape(2, 4, 3)
        active = obs["active"].astype(bool)
        assert per_slot[active].all()
        assert (per_slot[~active] == [False, True, False]).all()
        np.testing.assert_array_equal(env.env_method("action_masks", indices=[1])[0], masks[1])
        np.testing.assert_array_equal(env.get_attr("action_masks", indices=1)[0](), masks[1])
        obs, _, _, _ = env.step(np.ones((2, 4), dtype=np.int64))


# ---------------------------------------------------------------------- attributes
def test_get_set_attr_env_method_and_env_is_wrapped() -> None:
    env = make_vec_env(3, seed=0, R=0.5, filter="observation", scenario=SHORT)
    layouts = env.get_attr("layout")
    assert len(layouts) == 3 and layouts[0].position_margin_m > 0  # the widened layout
    assert env.get_attr("render_mode") == [None] * 3 and env.render_mode is None
    assert env.get_attr("n_flights", indices=[0, 2]) == [4, 4]
    with pytest.raises(AttributeError, match="no_such"):
        env.get_attr("no_such")
    assert not env.has_attr("no_such")
    env.set_attr("note", "x")
    assert env.get_attr("note") == ["x"] * 3
    with pytest.raises(ValueError, match="every sub-env"):
        env.set_attr("note", "y", indices=[0])
    with pytest.raises(ValueError, match=r"\[0, 3\)"):
        env.get_attr("layout", indices=[5])
    assert env.env_method("close") == [None] * 3
    with pytest.raises(ValueError, match="every sub-env"):
        env.env_method("close", indices=0)
    assert env.env_is_wrapped(Monitor) == [True] * 3
    assert env.env_is_wrapped(VectorStageWrapper, indices=[1]) == [True]
    assert env.env_is_wrapped(gym.wrappers.TimeLimit) == [False] * 3


def test_split_info_follows_the_vector_info_convention() -> None:
    info = {"a": np.arange(3), "b": {"c": np.ones((3, 2)), "_c": np.array([True, False, True])},
            "d": np.array([1.0, 2.0, 3.0]), "_d": np.array([False, True, False]), "e": "text"}
    rows = split_info(info, 3)
    assert rows[0] == {"a": 0, "b": {"c": pytest.approx(np.ones(2))}, "e": "text"}
    assert rows[1]["d"] == 2.0 and "c" not in rows[1]["b"] and "d" not in rows[2]


# ---------------------------------------------------------------------- construction errors
def test_construction_errors() -> None:
    with pytest.raises(TypeError, match="VectorEnv"):
        SB3VecEnv(gym.make("UASSep-v0"))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="DISABLED"):
        SB3VecEnv(gym.make_vec("UASSep-v0", num_envs=2, vectorization_mode="vector_entry_point"))
    with pytest.raises(TypeError, match="UASSep-v0"):
        SB3VecEnv(gym.make_vec("CartPole-v1", num_envs=2, vectorization_mode="sync"))
    with pytest.raises(ValueError, match="num_envs"):
        make_vec_env(0)
    with pytest.raises(ValueError, match="R must be in"):
        make_vec_env(2, R=1.5)
    with pytest.raises(ValueError, match="unknown model 'nope'"):
        make_vec_env(2, model="nope")
    with pytest.raises(ValueError, match="unknown filter 'adversarial'"):
        make_vec_env(2, filter="adversarial")
    with pytest.raises(TypeError, match="filter"):
        make_vec_env(2, filter=None)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="R_max"):
        make_vec_env(2, filter="action", R_max=-0.1)


# ---------------------------------------------------------------------- learning smoke tests
@pytest.fixture
def one_thread():  # type: ignore[no-untyped-def]
    """Tiny policies on a shared CPU: one intra-op thread is ~10x faster than spinning two."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.mark.usefixtures("one_thread")
def test_ppo_learns_a_few_hundred_steps_under_the_filter_stack() -> None:
    env = VecNormalize(make_vec_env(4, seed=0, R=0.5, filter="action", scenario=SHORT),
                       norm_obs_keys=["observation"])
    model = PPO("MultiInputPolicy", env, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu",
                policy_kwargs={"net_arch": [32]})
    model.learn(total_timesteps=512)
    assert model.num_timesteps == 512
    assert len(model.ep_info_buffer) > 0  # episode infos reached SB3's logger
    assert {"r", "l", "t", "nmac_count", "cost"} <= set(model.ep_info_buffer[0])
    action, _ = model.predict(env.reset(), deterministic=True)
    assert action.shape == (4, 4)


@pytest.mark.usefixtures("one_thread")
def test_maskable_ppo_samples_only_allowed_codes() -> None:
    env = make_vec_env(2, seed=0, R=0.5, filter="action", scenario=SHORT)
    model = MaskablePPO("MultiInputPolicy", env, n_steps=32, batch_size=32, n_epochs=1, seed=0,
                        device="cpu", policy_kwargs={"net_arch": [32]})
    model.learn(total_timesteps=64)
    buffer = model.rollout_buffer
    masks = buffer.action_masks.reshape(-1, 4, 3).astype(bool)
    actions = buffer.actions.reshape(-1, 4).astype(int)
    inactive = ~masks[:, :, 0]
    assert inactive.any() and (~inactive).any()
    assert (actions[inactive] == 1).all()  # aircraft not flying only ever hold
    obs = env.reset()
    action, _ = model.predict(obs, action_masks=env.action_masks())
    assert (action[~obs["active"].astype(bool)] == 1).all()


@pytest.mark.usefixtures("one_thread")
def test_evaluate_policy_reads_the_true_episode_returns() -> None:
    model = PPO("MultiInputPolicy", make_vec_env(2, seed=0, scenario=SHORT), n_steps=16, batch_size=32, seed=0,
                device="cpu", policy_kwargs={"net_arch": [16]})
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # e.g. SB3's "not wrapped with a Monitor" warning
        returns, lengths = evaluate_policy(model, make_vec_env(2, seed=5, R=0.5, filter="action", scenario=SHORT),
                                           n_eval_episodes=2, deterministic=True, return_episode_rewards=True)
    env = make_vec_env(2, seed=5, R=0.5, filter="action", scenario=SHORT)
    obs, total, steps, done = env.reset(), np.zeros(2), np.zeros(2, dtype=int), np.zeros(2, dtype=bool)
    while not done.all():
        action, _ = model.predict(obs, deterministic=True)
        obs, rewards, dones, _ = env.step(action)
        total += np.where(done, 0.0, rewards)
        steps += ~done
        done |= dones
    assert sorted(returns) == pytest.approx(sorted(total.tolist()), abs=1e-3)
    assert sorted(lengths) == sorted(steps.tolist())


def test_docstring_example() -> None:
    result = doctest.testmod(sb3_module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
