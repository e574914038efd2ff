"""The shared battery, run on every registered stage automatically (registering a stage is
all it takes): Gymnasium's check_env on the single-env wrapper, TorchRL's check_env_specs on
the transform, declared bounds respected, single == vector == transform equality (row ``i``
of a batch equals a single env seeded ``seed + i``, across autoresets), seeding, and the
standalone call."""

from __future__ import annotations

import importlib.util
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import check_env_specs

import uas_sep_env  # noqa: F401  (registers UASSep-v0)
from tests.conftest import QUICK
from uas_sep_env import UASSepTorchEnv
from uas_sep_env.keys import ACTION_KEY, ACTIVE_KEY, OBSERVATION_KEY, report_key
from uas_sep_env.stages import (
    ActionStage,
    StageEntry,
    StageTransform,
    StageWrapper,
    VectorStageWrapper,
    make_threat,
    registered_stages,
)


def _register_the_example_stage() -> None:
    """``examples/custom_stage.py`` registers a stage in one file; importing it is all the
    battery needs to run on it (the point of the registry)."""
    path = Path(__file__).resolve().parents[2] / "examples" / "custom_stage.py"
    spec = importlib.util.spec_from_file_location("custom_stage_example", path)
    assert spec is not None and spec.loader is not None
    if "custom_stage_example" not in sys.modules:
        module = importlib.util.module_from_spec(spec)
        sys.modules["custom_stage_example"] = module
        spec.loader.exec_module(module)


_register_the_example_stage()
ENTRIES = registered_stages()
IDS = [e.name for e in ENTRIES]


def stack(entry: StageEntry) -> list:
    """The stage under test, behind a threat when it is a filter (filters see degraded data)."""
    if entry.role == "threat":
        return [entry.build()]
    return [make_threat("adversarial", 0.3), entry.build()]


def gym_env(entry: StageEntry) -> gym.Env:
    env = gym.make("UASSep-v0", scenario=QUICK)
    for stage in stack(entry):
        env = StageWrapper(env, stage)
    return env


def vector_env(entry: StageEntry, num_envs: int) -> gym.vector.VectorEnv:
    envs = gym.make_vec("UASSep-v0", num_envs=num_envs, vectorization_mode="vector_entry_point",
                        scenario=QUICK)
    for stage in stack(entry):
        envs = VectorStageWrapper(envs, stage)
    return envs


def torch_env(entry: StageEntry, num_envs: int, seed: int) -> TransformedEnv:
    return TransformedEnv(UASSepTorchEnv(num_envs=num_envs, scenario=QUICK, seed=seed),
                          Compose(*[StageTransform(s) for s in stack(entry)]))


def nominal_actions(steps: int, n: int, seed: int = 0) -> np.ndarray:
    """A fixed sequence of codes, mostly accelerate (so the action filters intervene)."""
    return np.random.default_rng(seed).choice(3, size=(steps, n), p=[0.2, 0.3, 0.5]).astype(np.int64)


def test_the_example_stage_is_in_the_battery() -> None:
    assert "constant_bias" in IDS


@pytest.mark.parametrize("entry", ENTRIES, ids=IDS)
def test_gymnasium_check_env(entry: StageEntry) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "is different from the unwrapped version"
        check_env(gym_env(entry), skip_render_check=True)


@pytest.mark.parametrize("entry", ENTRIES, ids=IDS)
def test_torchrl_check_env_specs_and_bounds(entry: StageEntry) -> None:
    env = torch_env(entry, 2, seed=0)
    check_env_specs(env, seed=0)
    rollout = env.rollout(80, break_when_any_done=False)
    spec = env.observation_spec[OBSERVATION_KEY]
    low, high = spec.space.low.unsqueeze(1), spec.space.high.unsqueeze(1)
    for x in (rollout[OBSERVATION_KEY], rollout[("next", *OBSERVATION_KEY)]):
        assert ((x >= low) & (x <= high)).all(), "observations outside the declared bounds"
    assert (rollout[OBSERVATION_KEY][~rollout[ACTIVE_KEY].squeeze(-1)] == 0).all()
    # Nothing the stage adds reaches the policy's inputs: only observation and active.
    agents = env.observation_spec["agents"]
    assert set(agents.keys()) == {"observation", "active", "info"}


@pytest.mark.parametrize("entry", ENTRIES, ids=IDS)
def test_gym_observations_stay_in_the_declared_space(entry: StageEntry) -> None:
    env = gym_env(entry)
    obs, _ = env.reset(seed=3)
    for action in nominal_actions(120, env.unwrapped.n_flights):
        assert env.observation_space.contains(obs)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            obs, _ = env.reset()


def _report(entry: StageEntry) -> str | None:
    last = stack(entry)[-1]
    return last.report_key if isinstance(last, ActionStage) else None


@pytest.mark.parametrize("entry", ENTRIES, ids=IDS)
def test_vector_env_equals_single_envs_across_autoreset(entry: StageEntry) -> None:
    """Sub-env i of the vector env equals a single env seeded seed + i, step by step, through
    the end of the first episodes and the (NEXT_STEP) autoreset into the second."""
    rows, seed, steps = 3, 40, 320
    singles = [gym_env(entry) for _ in range(rows)]
    envs = vector_env(entry, rows)
    n = singles[0].unwrapped.n_flights
    single_obs = [env.reset(seed=seed + i)[0] for i, env in enumerate(singles)]
    vobs, _ = envs.reset(seed=seed)
    plan, key = nominal_actions(steps, n, seed=1), _report(entry)
    pending = np.zeros(rows, dtype=bool)
    restarts = 0
    for t in range(steps):
        for i in range(rows):
            assert np.array_equal(vobs["observation"][i], single_obs[i]["observation"]), (t, i)
        vobs, _, vterm, vtrunc, vinfo = envs.step(np.broadcast_to(plan[t], (rows, n)).copy())
        for i, env in enumerate(singles):
            if pending[i]:  # the vector env restarts it this step and ignores its action
                single_obs[i], _ = env.reset()
                restarts += 1
                assert vinfo[key]["decisions"][i] == 0 if key else True
                continue
            single_obs[i], _, term, trunc, info = env.step(plan[t])
            assert bool(vterm[i]) == term and bool(vtrunc[i]) == trunc
            if key:
                assert np.array_equal(vinfo[key]["filtered_action"][i], info[key]["filtered_action"])
        pending = np.asarray(vterm) | np.asarray(vtrunc)
    assert restarts > 0, "the run must cross an autoreset"


@pytest.mark.parametrize("entry", ENTRIES, ids=IDS)
def test_transform_equals_single_envs_across_partial_resets(entry: StageEntry) -> None:
    """Row i of the TorchRL env equals a single env seeded seed + i, through the partial
    resets ``step_and_maybe_reset`` makes when row episodes end (a stage's per-row state
    restarts for the reset rows only)."""
    rows, seed, steps = 3, 40, 320
    singles = [gym_env(entry) for _ in range(rows)]
    tenv = torch_env(entry, rows, seed=seed)
    n = singles[0].unwrapped.n_flights
    single_obs = [env.reset(seed=seed + i)[0] for i, env in enumerate(singles)]
    td = tenv.reset()
    plan, key = nominal_actions(steps, n, seed=2), _report(entry)
    resets = 0
    for t in range(steps):
        for i in range(rows):
            assert np.array_equal(td[OBSERVATION_KEY][i].numpy(), single_obs[i]["observation"]), (t, i)
        td[ACTION_KEY] = torch.as_tensor(np.broadcast_to(plan[t], (rows, n)).copy())
        td, td_next = tenv.step_and_maybe_reset(td)
        done = td["next", "done"].squeeze(-1)
        for i, env in enumerate(singles):
            single_obs[i], _, term, trunc, info = env.step(plan[t])
            assert bool(done[i]) == (term or trunc)
            if key:
                assert np.array_equal(td[("next", *report_key(key, "filtered_action"))][i].numpy(),
                                      info[key]["filtered_action"])
            if term or trunc:
                single_obs[i], _ = env.reset()
                resets += 1
        td = td_next
    assert resets > 0, "the run must cross a partial reset"


@pytest.mark.parametrize("entry", ENTRIES, ids=IDS)
def test_same_seed_same_run_and_traffic_untouched(entry: StageEntry) -> None:
    def run(seed: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
        env = gym_env(entry)
        obs, info = env.reset(seed=seed)
        seen, truth = [obs["observation"]], [info["positions_m"]]
        for action in nominal_actions(60, env.unwrapped.n_flights):
            obs, *_, info = env.step(action)
            seen.append(obs["observation"])
            truth.append(info["positions_m"])
        return seen, truth

    a, b = run(5), run(5)
    assert all(np.array_equal(x, y) for x, y in zip(a[0], b[0], strict=True))
    if entry.role != "action_filter":
        bare = gym.make("UASSep-v0", scenario=QUICK)
        bare.reset(seed=5)
        truth = [bare.step(action)[-1]["positions_m"] for action in nominal_actions(60, 8)]
        assert all(np.array_equal(x, y) for x, y in zip(a[1][1:], truth, strict=True)), \
            "an observation stage must not change the traffic"


DETERMINISTIC = [e for e in ENTRIES if not e.cls.needs_truth and not e.cls.random]


@pytest.mark.parametrize("entry", DETERMINISTIC, ids=[e.name for e in DETERMINISTIC])
def test_standalone_call_matches_the_wrapper(entry: StageEntry) -> None:
    """The standalone object on the rows the wrapper received gives what the wrapper did
    (deterministic stages: random ones draw from their own seed when standalone)."""
    wrapped = StageWrapper(gym.make("UASSep-v0", scenario=QUICK), entry.build())
    airspace = wrapped.unwrapped.airspace
    wrapped.reset(seed=2)
    stage = entry.build(layout=wrapped.stage.layout)
    for action in nominal_actions(50, 8):
        received = airspace.true_observation()[0].numpy().copy()  # what the wrapper's stage reads
        if isinstance(stage, ActionStage):
            filtered, _ = stage.filter(received, action)
            *_, info = wrapped.step(action)
            assert np.array_equal(filtered, info[stage.report_key]["filtered_action"])
        else:
            obs, *_ = wrapped.step(action)
            ids = airspace.intruder_ids[0].numpy()  # per-aircraft stages need the slot identities
            # (a threat with a sensing form wrote its output into the simulator's rows)
            assert np.array_equal(stage(airspace.true_observation()[0].numpy(), intruder_ids=ids),
                                  obs["observation"])
