"""The wrappers and transforms with Gymnasium's and TorchRL's own tools: no false alarm from the
env checker, a spec that serialises, pickling after reset, rescaling refused with one clear
error, and the documented NormalizeObservation recipe."""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from uas_sep_env.wrappers import CBFActionFilter, GNSSDegradation, ScaleObservation, StageWrapper

import uas_sep_env  # noqa: F401 - registers UASSep-v0
from uas_sep_env.stages import make_filter, make_threat


def test_the_env_checker_sees_what_its_space_describes() -> None:
    """The checker between the stage and the simulator checks the simulator's own output (its
    first reset and step run post hoc), and the run is the same as without the checker."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # Gymnasium's "obs is not within the observation space" included
        checked = GNSSDegradation(gym.make("UASSep-v0"), R=1.0, model="uniform")
        plain = GNSSDegradation(gym.make("UASSep-v0", disable_env_checker=True), R=1.0, model="uniform")
        a, _ = checked.reset(seed=3)
        b, _ = plain.reset(seed=3)
        rng = np.random.default_rng(0)
        for _ in range(60):
            action = rng.integers(0, 3, checked.action_space.shape)
            a, *_ = checked.step(action)
            b, *_ = plain.step(action)
            assert np.array_equal(a["observation"], b["observation"])
            assert checked.observation_space.contains(a)


def test_stage_wrapper_spec_is_plain_data() -> None:
    env = StageWrapper(StageWrapper(gym.make("UASSep-v0"), make_threat("adversarial", 0.5)),
                       make_filter("action", 0.4, solver="exact"))
    text = env.spec.to_json()
    assert '"stage": "adversarial"' in text and '"solver": "exact"' in text
    again = gym.make(gym.envs.registration.EnvSpec.from_json(text))
    first, _ = env.reset(seed=1)
    second, _ = again.reset(seed=1)
    assert np.array_equal(first["observation"], second["observation"])
    with pytest.raises(TypeError, match="Stage"):
        StageWrapper(gym.make("UASSep-v0"), 3)  # type: ignore[arg-type]


def test_exact_cbf_filter_pickles_after_reset() -> None:
    env = CBFActionFilter(gym.make("UASSep-v0"), R_max=0.5, solver="exact")
    env.reset(seed=0)
    env.step(np.ones(env.action_space.shape, np.int64))
    copy = pickle.loads(pickle.dumps(env))
    action = np.full(env.action_space.shape, 2, np.int64)
    original, duplicate = env.step(action), copy.step(action)
    assert np.array_equal(original[0]["observation"], duplicate[0]["observation"])
    assert np.array_equal(original[4]["cbf"]["filtered_action"], duplicate[4]["cbf"]["filtered_action"])


def test_stages_refuse_rescaled_observations() -> None:
    from torchrl.envs import Compose, ObservationNorm, TransformedEnv

    from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv
    from uas_sep_env.filters import GNSSDegradationTransform, ObservationFilterTransform
    from uas_sep_env.keys import OBSERVATION_KEY

    with pytest.raises(TypeError, match="not in physical units"):
        GNSSDegradation(ScaleObservation(gym.make("UASSep-v0")), R=0.5)
    for scale in (100.0, 0.01):  # shrinks or widens the bounds: refused by class either way
        norm = ObservationNorm(loc=0.0, scale=scale, in_keys=[OBSERVATION_KEY])
        env = TransformedEnv(UASSepTorchEnv(2), Compose(norm, GNSSDegradationTransform(0.5)))
        with pytest.raises(TypeError, match="placed after ObservationNorm"):
            env.reset()  # before any step runs on scaled values
        with pytest.raises(TypeError, match="placed after ObservationNorm"):
            env.observation_spec  # noqa: B018 - and whenever the specs are built
    # the right order works, and check_env_specs agrees
    from torchrl.envs.utils import check_env_specs

    env = TransformedEnv(UASSepTorchEnv(2), Compose(
        GNSSDegradationTransform(0.5), ObservationFilterTransform(0.5),
        ObservationNorm(loc=0.0, scale=100.0, in_keys=[OBSERVATION_KEY])))
    torch.manual_seed(0)
    check_env_specs(env, seed=0)


def test_normalize_after_flatten_as_documented() -> None:
    env = gym.wrappers.NormalizeObservation(gym.wrappers.FlattenObservation(
        GNSSDegradation(gym.make("UASSep-v0"), R=0.5)))
    env.reset(seed=0)
    for _ in range(3):
        obs, *_ = env.step(env.action_space.sample())
    assert obs.ndim == 1 and np.isfinite(obs).all()
