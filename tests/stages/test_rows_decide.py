"""Intruders come from the rows a stage receives: a foreign wrapper (or transform) between the
simulator and a filter that empties intruder slots changes what the filter sees, and the
filter's output equals the standalone stage applied to exactly those rows (single env, vector
env, TorchRL; observation filter and CBF filter; with the sensing pass on and off)."""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from torchrl.envs import Compose, Transform, TransformedEnv
from uas_sep_env.wrappers import CBFActionFilter, GNSSDegradation, ObservationFilter
from uas_sep_env.wrappers import vector as vector_wrappers

import uas_sep_env  # noqa: F401  (registers UASSep-v0)
from tests.conftest import QUICK
from tests.stages.helpers import all_post_hoc
from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv
from uas_sep_env.keys import ACTION_KEY, OBSERVATION_KEY, report_key
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.stages import CBFSafetyFilter, StageTransform, WorstCaseObservationFilter, make_threat

SHORT = dataclasses.replace(QUICK, time_limit_s=60)
NUM_ENVS = 3
STEPS = 40
FIRST_EMPTIED = ObservationLayout().intruder_column(1, "rel_east")  # 9: slot 1 onward, validity included


def _keep_nearest(rows: np.ndarray) -> np.ndarray:
    """A Remote ID outage that keeps only the nearest intruder (slot 0) of every row."""
    rows = np.array(rows, dtype=np.float32, copy=True)
    rows[..., FIRST_EMPTIED:] = 0.0
    return rows


class KeepNearest(gym.ObservationWrapper):
    """The user's single-env wrapper; ``seen`` holds the rows it last handed on."""

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        self.seen = _keep_nearest(observation["observation"])
        return {**observation, "observation": self.seen}


class VectorKeepNearest(gym.vector.VectorObservationWrapper):
    """The same outage for a vector env."""

    def observations(self, observations: dict[str, Any]) -> dict[str, Any]:
        self.seen = _keep_nearest(observations["observation"])
        return {**observations, "observation": self.seen}


class TorchKeepNearest(Transform):
    """The same outage as a TorchRL transform."""

    def __init__(self) -> None:
        super().__init__(in_keys=[OBSERVATION_KEY], out_keys=[OBSERVATION_KEY])

    def _call(self, next_tensordict):  # type: ignore[no-untyped-def]
        rows = next_tensordict.get(OBSERVATION_KEY).clone()
        rows[..., FIRST_EMPTIED:] = 0.0
        self.seen = rows.clone()
        next_tensordict.set(OBSERVATION_KEY, rows)
        return next_tensordict

    def _reset(self, tensordict, tensordict_reset):  # type: ignore[no-untyped-def]
        return self._call(tensordict_reset)


def _bits_equal(a: Any, b: Any) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and bool(np.array_equal(a, b))


@pytest.fixture(params=["in_sensing", "post_hoc"])
def sensing(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    if request.param == "post_hoc":
        all_post_hoc(monkeypatch)
    return request.param


@pytest.mark.parametrize("degraded", [False, True])
def test_single_observation_filter_sees_the_rows(sensing: str, degraded: bool) -> None:
    env: Any = gym.make("UASSep-v0", scenario=SHORT)
    if degraded:
        env = GNSSDegradation(env, R=0.5)
    outage = env = KeepNearest(env)
    env = ObservationFilter(env, R_max=0.5)
    reference = WorstCaseObservationFilter(R_max=0.5)
    rng = np.random.default_rng(3)
    obs, _ = env.reset(seed=5)
    differences = int(not _bits_equal(obs["observation"], reference(outage.seen, obs["active"])))
    for _ in range(STEPS):
        obs, _, terminated, truncated, _ = env.step(rng.integers(0, 3, SHORT.n_flights))
        differences += int(not _bits_equal(obs["observation"], reference(outage.seen, obs["active"])))
        if terminated or truncated:
            break
    assert differences == 0


@pytest.mark.parametrize("degraded", [False, True])
def test_single_cbf_filter_sees_the_rows(sensing: str, degraded: bool) -> None:
    env: Any = gym.make("UASSep-v0", scenario=SHORT)
    if degraded:
        env = GNSSDegradation(env, R=0.5)
    outage = env = KeepNearest(env)
    env = CBFActionFilter(env, R_max=0.5)
    reference = CBFSafetyFilter(R_max=0.5)
    rng = np.random.default_rng(3)
    obs, _ = env.reset(seed=5)
    differences = 0
    for _ in range(STEPS):
        seen, active = outage.seen.copy(), obs["active"]
        nominal = rng.integers(0, 3, SHORT.n_flights)
        expected, report = reference.filter(seen, nominal, active)
        obs, _, terminated, truncated, info = env.step(nominal)
        differences += int(not _bits_equal(info["cbf"]["filtered_action"], expected))
        differences += int(not _bits_equal(info["cbf"]["min_barrier"], report.min_barrier))
        if terminated or truncated:
            break
    assert differences == 0


@pytest.mark.parametrize("degraded", [False, True])
def test_vector_filters_see_the_rows(sensing: str, degraded: bool) -> None:
    envs: Any = gym.make_vec("UASSep-v0", num_envs=NUM_ENVS, vectorization_mode="vector_entry_point",
                             scenario=SHORT)
    if degraded:
        envs = vector_wrappers.GNSSDegradation(envs, R=0.5)
    outage = envs = VectorKeepNearest(envs)
    envs = vector_wrappers.CBFActionFilter(envs, R_max=0.5)
    filtered = envs = vector_wrappers.ObservationFilter(envs, R_max=0.5)
    observation_filter, cbf = WorstCaseObservationFilter(R_max=0.5), CBFSafetyFilter(R_max=0.5)
    rng = np.random.default_rng(3)
    obs, _ = envs.reset(seed=5)
    differences = int(not _bits_equal(obs["observation"], observation_filter(outage.seen, obs["active"])))
    for _ in range(STEPS):
        seen, active = outage.seen.copy(), obs["active"]
        nominal = rng.integers(0, 3, (NUM_ENVS, SHORT.n_flights))
        pending = np.asarray(filtered.unwrapped.autoreset_pending, dtype=bool)
        expected, report = cbf.filter(seen, nominal, active & ~pending[:, None])
        obs, _, _, _, info = envs.step(nominal)
        differences += int(not _bits_equal(info["cbf"]["filtered_action"], expected))
        differences += int(not _bits_equal(info["cbf"]["min_barrier"], report.min_barrier))
        differences += int(not _bits_equal(obs["observation"], observation_filter(outage.seen, obs["active"])))
    assert differences == 0


@pytest.mark.parametrize("degraded", [False, True])
def test_torchrl_filters_see_the_rows(sensing: str, degraded: bool) -> None:
    transforms: list[Transform] = [StageTransform(make_threat("adversarial", R=0.5))] if degraded else []
    outage = TorchKeepNearest()
    transforms += [outage, StageTransform(CBFSafetyFilter(R_max=0.5)),
                   StageTransform(WorstCaseObservationFilter(R_max=0.5))]
    env = TransformedEnv(UASSepTorchEnv(num_envs=NUM_ENVS, scenario=SHORT, seed=5), Compose(*transforms))
    observation_filter, cbf = WorstCaseObservationFilter(R_max=0.5), CBFSafetyFilter(R_max=0.5)
    g = torch.Generator().manual_seed(3)
    td = env.reset()

    def active() -> torch.Tensor:
        return td.get(("agents", "active")).reshape(NUM_ENVS, -1)

    differences = int(not torch.equal(td.get(OBSERVATION_KEY), observation_filter(outage.seen, active())))
    for _ in range(STEPS):
        seen = outage.seen.clone()
        nominal = torch.randint(0, 3, (NUM_ENVS, SHORT.n_flights), generator=g)
        expected, report = cbf.filter(seen, nominal, active())
        td.set(ACTION_KEY, nominal)
        td = env.step(td)
        differences += int(not torch.equal(td.get(("next", *report_key("cbf", "filtered_action"))), expected))
        differences += int(not torch.equal(td.get(report_key("cbf", "min_barrier")).squeeze(-1), report.min_barrier))
        td = td.get("next")
        differences += int(not torch.equal(td.get(OBSERVATION_KEY), observation_filter(outage.seen, active())))
    assert differences == 0
