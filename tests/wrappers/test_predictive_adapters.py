"""The named predictive-filter adapters are the registry's stages in the generic adapters."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from torchrl.envs import Compose, TransformedEnv
from uas_sep_env.wrappers import GNSSDegradation, PredictiveActionFilter, RightOfWayActionFilter
from uas_sep_env.wrappers import vector as vec

import uas_sep_env  # noqa: F401
from uas_sep_env import UASSepTorchEnv
from uas_sep_env.filters import PredictiveFilterTransform, RightOfWayFilterTransform
from uas_sep_env.keys import ACTION_KEY, OBSERVATION_KEY, report_key
from uas_sep_env.stages import (
    PredictiveSafetyFilter,
    RightOfWayPredictiveFilter,
    StageTransform,
    StageWrapper,
    VectorStageWrapper,
)

CASES = [(PredictiveActionFilter, vec.PredictiveActionFilter, PredictiveFilterTransform, PredictiveSafetyFilter),
         (RightOfWayActionFilter, vec.RightOfWayActionFilter, RightOfWayFilterTransform, RightOfWayPredictiveFilter)]


def _codes(steps: int, n: int) -> np.ndarray:
    return np.random.default_rng(0).choice(3, size=(steps, n), p=[0.2, 0.3, 0.5]).astype(np.int64)


@pytest.mark.parametrize(("wrapper", "vector", "transform", "stage"), CASES)
def test_named_adapters_equal_the_generic_ones(wrapper, vector, transform, stage) -> None:  # type: ignore[no-untyped-def]
    named = wrapper(GNSSDegradation(gym.make("UASSep-v0"), R=0.5), R_max=0.7, horizon_s=20)
    generic = StageWrapper(GNSSDegradation(gym.make("UASSep-v0"), R=0.5), stage(0.7, horizon_s=20))
    key = stage.report_key
    named.reset(seed=1)
    generic.reset(seed=1)
    overrides = 0
    for codes in _codes(400, named.unwrapped.n_flights):
        _, _, _, _, a = named.step(codes)
        _, _, _, _, b = generic.step(codes)
        assert np.array_equal(a[key]["filtered_action"], b[key]["filtered_action"])
        overrides += int(a[key]["overridden"].sum())
    assert overrides > 0
    envs = vector(vec.GNSSDegradation(
        gym.make_vec("UASSep-v0", num_envs=2, vectorization_mode="vector_entry_point"), R=0.5), R_max=0.7)
    assert isinstance(envs, VectorStageWrapper) and isinstance(envs.stage, stage)
    t = transform(0.7, horizon_s=20)
    assert isinstance(t, StageTransform) and isinstance(t.stage, stage) and t.stage.horizon_s == 20


@pytest.mark.parametrize(("wrapper", "vector", "transform", "stage"), CASES)
def test_transform_reports(wrapper, vector, transform, stage) -> None:  # type: ignore[no-untyped-def]
    env = TransformedEnv(UASSepTorchEnv(num_envs=2, seed=0), Compose(transform(0.7)))
    td = env.reset()
    td[ACTION_KEY] = torch.full(td[OBSERVATION_KEY].shape[:-1], 2)
    td = env.step(td)
    assert td[("next", *report_key(stage.report_key, "filtered_action"))].shape == td[ACTION_KEY].shape
    with pytest.raises(ValueError, match="R_max"):
        transform(1.5)
