"""The envs' construction boundary: unknown keywords name the wrapper that holds the setting,
the device is checked once with one clear error, and ``make_vec(..., max_episode_steps=N)``
truncates on the fast path."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import uas_sep_env  # noqa: F401 - registers UASSep-v0
from uas_sep_env.adapters.envs.gym_env import UASSepEnv
from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv
from uas_sep_env.adapters.envs.vector_env import UASSepVectorEnv
from uas_sep_env.scenario import default_scenario
from uas_sep_env.simulator.core import BatchedAirspace
from uas_sep_env.validation import check_device


@pytest.mark.parametrize(("keyword", "points_to"), [
    ("R", "uas_sep_env.wrappers.GNSSDegradation"), ("model", "GNSSDegradation"),
    ("R_max", "ObservationFilter"), ("filter", "CBFActionFilter"),
    ("sensing_rang_m", "did you mean 'sensing_range_m'?"),
])
def test_unknown_keywords_point_to_the_wrapper(keyword: str, points_to: str) -> None:
    with pytest.raises(TypeError, match=f"unexpected keyword argument '{keyword}'") as info:
        gym.make("UASSep-v0", **{keyword: 0.5})
    assert points_to in str(info.value)
    for cls, adapter in ((UASSepVectorEnv, "wrappers.vector."), (UASSepTorchEnv, "Transform(")):
        with pytest.raises(TypeError, match=f"'{keyword}'") as info:
            cls(**{keyword: 0.5})
        if keyword in ("R", "R_max"):
            assert adapter in str(info.value)


@pytest.mark.parametrize(("device", "error", "fragment"), [
    (None, TypeError, "device must be a string or a torch.device"),
    (3, TypeError, "got 3"),
    ("meta", ValueError, "device 'meta' is not supported"),
    ("mps", ValueError, "device 'mps' is not supported"),
    ("garbage", ValueError, "device 'garbage' is not a torch device"),
])
def test_bad_devices_are_one_error_at_construction(device: object, error: type, fragment: str) -> None:
    for build in (lambda: UASSepTorchEnv(device=device), lambda: UASSepEnv(device=device),
                  lambda: BatchedAirspace(default_scenario(), device=device)):
        with pytest.raises(error, match=fragment) as info:
            build()
        assert "reward_fn" not in str(info.value)  # not blamed on the reward probe any more


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks a machine without CUDA")
def test_cuda_without_cuda_says_so() -> None:
    with pytest.raises(ValueError, match="device 'cuda' is not available on this machine.*use 'cpu'"):
        UASSepTorchEnv(device="cuda")
    assert check_device("cpu") == torch.device("cpu")


def test_make_vec_takes_max_episode_steps() -> None:
    envs = gym.make_vec("UASSep-v0", num_envs=4, vectorization_mode="vector_entry_point", max_episode_steps=50)
    assert isinstance(envs.unwrapped, UASSepVectorEnv) and envs.unwrapped.max_episode_steps == 50
    envs.reset(seed=0)
    hold = np.ones((4, envs.unwrapped.n_flights), np.int64)
    for step in range(1, 51):
        _, _, terminated, truncated, info = envs.step(hold)
        assert not terminated.any()
        assert truncated.all() == (step == 50) and truncated.any() == (step == 50)
    assert info["_episode_stats"].all()
    _, reward, terminated, truncated, _ = envs.step(hold)  # the autoreset step
    assert not (terminated.any() or truncated.any()) and not reward.any()
    for _ in range(50):
        _, _, _, truncated, _ = envs.step(hold)
    assert truncated.all()  # the next episodes are cut at 50 steps too
    with pytest.raises(ValueError, match="max_episode_steps"):
        UASSepVectorEnv(2, max_episode_steps=0)
