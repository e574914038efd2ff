"""The one plan (:mod:`uas_sep_env.stages.plan`): a stack given to the simulator with
``stages=`` equals, bit for bit, the same stages as Gymnasium wrappers -- single env and
vector env, through autoresets and a partial reset, every observation, reward, done flag,
report and Remote ID entry -- with the sensing pass on and with every stage post hoc."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import uas_sep_env  # noqa: F401  (registers UASSep-v0)
from tests.stages.helpers import all_post_hoc
from tests.stages.test_in_sensing_gym import NUM_ENVS, SHORT, _assert_same, _stage
from uas_sep_env.core import BatchedAirspace
from uas_sep_env.envs.gym_env import UASSepEnv
from uas_sep_env.envs.vector_env import UASSepVectorEnv
from uas_sep_env.stages import StageWrapper, VectorStageWrapper, make_filter, make_threat
from uas_sep_env.stages.plan import StagePlan


def _make(kind: str, vector: bool) -> Any:
    extra: dict[str, Callable[[], Any]] = {
        "gauss_markov": lambda: make_threat("gauss_markov", R=0.6, sigma_speed_mps=1.0),
        "dropout": lambda: make_threat("dropout", R=0.5),
        "weighted": lambda: make_filter("observation", R_max=0.5, aircraft_bounds="accuracy"),
    }
    return extra[kind]() if kind in extra else _stage(kind, vector)


def _record(out: list[np.ndarray], info: dict[str, Any]) -> None:
    for key in sorted(info):
        value = info[key]
        if key.startswith(("cbf", "_cbf", "remote_id")):
            values = value if isinstance(value, dict) else {"": value}
            out.extend(np.asarray(values[name]).copy() for name in sorted(values))


def _vector_run(kinds: tuple[str, ...], given: bool, steps: int = 110) -> list[np.ndarray]:
    stages = [_make(kind, vector=True) for kind in kinds]
    if given:
        envs: Any = UASSepVectorEnv(NUM_ENVS, scenario=SHORT, stages=stages)
    else:
        envs = UASSepVectorEnv(NUM_ENVS, scenario=SHORT)
        for stage in stages:
            envs = VectorStageWrapper(envs, stage)
    rng = np.random.default_rng(4)
    obs, info = envs.reset(seed=7)
    out = [obs["observation"].copy()]
    _record(out, info)
    for t in range(steps):
        obs, reward, terminated, truncated, info = envs.step(rng.integers(0, 3, (NUM_ENVS, SHORT.n_flights)))
        out += [obs["observation"].copy(), reward.copy(), terminated | truncated]
        _record(out, info)
        if t == 45:
            obs, info = envs.reset(options={"reset_mask": np.array([True, False, False, True])})
            out.append(obs["observation"].copy())
            _record(out, info)
    return out


def _single_run(kinds: tuple[str, ...], given: bool, episodes: int = 2) -> list[np.ndarray]:
    stages = [_make(kind, vector=False) for kind in kinds]
    if given:
        env: Any = gym.make("UASSep-v0", scenario=SHORT, stages=stages)
    else:
        env = gym.make("UASSep-v0", scenario=SHORT)
        for stage in stages:
            env = StageWrapper(env, stage)
    rng = np.random.default_rng(4)
    out: list[np.ndarray] = []
    for episode in range(episodes):
        obs, info = env.reset(seed=11 + episode)
        out.append(obs["observation"].copy())
        _record(out, info)
        for _ in range(70):
            obs, reward, terminated, truncated, info = env.step(rng.integers(0, 3, SHORT.n_flights))
            out += [obs["observation"].copy(), np.array([reward])]
            _record(out, info)
            if terminated or truncated:
                break
    return out


CHAINS = [("adversarial", "cbf", "observation"), ("observation", "cbf"), ("cbf", "exact"),
          ("gauss_markov", "cbf", "weighted"), ("dropout", "observation", "cbf")]


@pytest.mark.parametrize("post_hoc", [False, True], ids=["in-pass", "post-hoc"])
@pytest.mark.parametrize("kinds", CHAINS)
def test_vector_env_stages_equal_the_wrapper_stack(monkeypatch: pytest.MonkeyPatch, kinds: tuple[str, ...],
                                                   post_hoc: bool) -> None:
    with monkeypatch.context() as m:
        if post_hoc:
            all_post_hoc(m)
        given = _vector_run(kinds, given=True)
        wrapped = _vector_run(kinds, given=False)
    assert len(given) > 300
    _assert_same(given, wrapped)
    bare = _vector_run((), given=True)
    assert not all(np.array_equal(a, b) for a, b in zip(given, bare, strict=False))  # the stages did act


@pytest.mark.parametrize("kinds", CHAINS[:4])
def test_single_env_stages_equal_the_wrapper_stack(kinds: tuple[str, ...]) -> None:
    _assert_same(_single_run(kinds, given=True), _single_run(kinds, given=False))


def test_spaces_are_widened_and_reports_present() -> None:
    stages = [make_threat("adversarial", R=0.7), make_filter("action", R_max=0.6)]
    env = UASSepEnv(scenario=SHORT, stages=stages)
    wrapped = StageWrapper(StageWrapper(UASSepEnv(scenario=SHORT), stages[0]), stages[1])
    assert env.observation_space == wrapped.observation_space
    assert env.observation_space != UASSepEnv(scenario=SHORT).observation_space
    check_env(env, skip_render_check=True)
    env.reset(seed=0)
    *_, info = env.step(np.ones(SHORT.n_flights, dtype=np.int64))
    assert set(info["cbf"]) >= {"nominal_action", "filtered_action", "overridden", "infeasible", "decisions"}


def test_simulator_takes_a_plan_once() -> None:
    plan = StagePlan([make_threat("uniform", R=0.5)])
    BatchedAirspace(SHORT, num_envs=2, stages=plan)
    with pytest.raises(ValueError, match="already belongs"):
        BatchedAirspace(SHORT, num_envs=2, stages=plan)
    with pytest.raises(TypeError, match="stages"):
        BatchedAirspace(SHORT, num_envs=2, stages=[make_threat("uniform", R=0.5)])  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="stages"):
        StagePlan(make_threat("uniform", R=0.5))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="same key"):
        StagePlan([make_filter("action", R_max=0.5), make_filter("action", R_max=0.6)])


def test_a_wrapper_above_a_simulator_with_stages_runs_post_hoc() -> None:
    """A stage wrapper above an env built with stages sees that env's output (the simulator
    keeps its own plan): equal to the all-wrapper stack."""
    def run(given: bool) -> list[np.ndarray]:
        inner = [make_threat("adversarial", R=0.7)]
        env: Any = UASSepEnv(scenario=SHORT, stages=inner) if given else StageWrapper(UASSepEnv(scenario=SHORT),
                                                                                        inner[0])
        env = StageWrapper(env, make_filter("observation", R_max=0.5))
        obs, _ = env.reset(seed=3)
        out = [obs["observation"].copy()]
        for _ in range(30):
            obs, *_ = env.step(np.ones(SHORT.n_flights, dtype=np.int64))
            out.append(obs["observation"].copy())
        return out

    _assert_same(run(True), run(False))


def test_parameters_edited_in_place_are_read_every_pass() -> None:
    R = torch.tensor([0.2, 0.9])
    envs = UASSepVectorEnv(2, scenario=SHORT, stages=[make_threat("adversarial", R=R)])
    reference = VectorStageWrapper(UASSepVectorEnv(2, scenario=SHORT), make_threat("adversarial", R=R))
    envs.reset(seed=1)
    reference.reset(seed=1)
    hold = np.ones((2, SHORT.n_flights), dtype=np.int64)
    for t in range(20):
        if t == 10:
            R[0] = 0.8
        a, b = envs.step(hold)[0], reference.step(hold)[0]
        assert np.array_equal(a["observation"], b["observation"])


def _torch_run(kinds: tuple[str, ...], given: bool, steps: int = 130) -> Any:
    from torchrl.envs import Compose, TransformedEnv

    from uas_sep_env.envs.torchrl_env import UASSepTorchEnv
    from uas_sep_env.keys import ACTION_KEY
    from uas_sep_env.stages import StageTransform

    stages = [_make(kind, vector=True) for kind in kinds]
    if given:
        env: Any = UASSepTorchEnv(NUM_ENVS, scenario=SHORT, stages=stages, seed=5)
    else:
        env = TransformedEnv(UASSepTorchEnv(NUM_ENVS, scenario=SHORT, seed=5),
                             Compose(*(StageTransform(s) for s in stages)))
    generator = torch.Generator().manual_seed(9)

    def policy(td: Any) -> Any:
        return td.set(ACTION_KEY, torch.randint(0, 3, (NUM_ENVS, SHORT.n_flights), generator=generator))

    return env, env.rollout(steps, policy, break_when_any_done=False)


@pytest.mark.parametrize("kinds", [("adversarial", "cbf", "observation"), ("gauss_markov", "cbf", "weighted"),
                                   ("cbf", "exact")])
def test_torch_env_stages_equal_the_transform_stack(kinds: tuple[str, ...]) -> None:
    from torchrl.envs.utils import check_env_specs

    env, given = _torch_run(kinds, given=True)
    _, stacked = _torch_run(kinds, given=False)
    check_env_specs(env)
    assert bool(given.get(("next", "done")).any())  # through autoresets
    keys = [("next", "agents", "observation"), ("next", "agents", "reward"), ("agents", "observation")]
    keys += [k for k in stacked.keys(True, True) if "cbf" in k or "remote_id" in k]
    assert len(keys) > 6
    for key in keys:
        a, b = given.get(key), stacked.get(key)
        assert a.dtype == b.dtype and a.shape == b.shape, key
        assert torch.equal(a.view(-1).view(torch.uint8) if a.is_floating_point() else a,
                           b.view(-1).view(torch.uint8) if b.is_floating_point() else b), key


def test_torch_kernel_runs_the_whole_stack_after_the_pass() -> None:
    """With the torch kernel nothing runs in the pass (in_pass 0); the same results."""
    stack = [make_threat("adversarial", R=0.7), make_filter("action", R_max=0.6)]
    torch_env = UASSepEnv(scenario=SHORT, stages=stack, kernel="torch")
    fused_env = UASSepEnv(scenario=SHORT, stages=stack)
    assert torch_env.airspace.stages.in_pass == 0
    assert fused_env.airspace.stages.in_pass == (2 if fused_env.airspace.kernel == "fused" else 0)
    out = []
    for env in (torch_env, fused_env):
        obs, _ = env.reset(seed=4)
        run = [obs["observation"].copy()]
        for _ in range(40):
            obs, _, _, _, info = env.step(np.full(SHORT.n_flights, 2, dtype=np.int64))
            run += [obs["observation"].copy(), info["cbf"]["filtered_action"].copy()]
        out.append(run)
    _assert_same(*out)


@pytest.mark.parametrize("kinds", [("adversarial", "cbf", "observation"), ("gauss_markov", "cbf")])
def test_vector_env_without_autoreset_equals_the_wrapper_stack(kinds: tuple[str, ...]) -> None:
    """``autoreset_mode="Disabled"``, ``max_episode_steps``, sub-envs restarted by
    ``reset_mask`` only (the same-step resets SB3 builds on)."""
    def run(given: bool) -> list[np.ndarray]:
        stages = [_make(kind, vector=True) for kind in kinds]
        options: dict[str, Any] = {"scenario": SHORT, "autoreset_mode": "Disabled", "max_episode_steps": 25}
        envs: Any = UASSepVectorEnv(NUM_ENVS, stages=stages, **options) if given else UASSepVectorEnv(NUM_ENVS,
                                                                                                      **options)
        if not given:
            for stage in stages:
                envs = VectorStageWrapper(envs, stage)
        rng = np.random.default_rng(8)
        obs, info = envs.reset(seed=5)
        out = [obs["observation"].copy()]
        for _ in range(70):
            obs, reward, terminated, truncated, info = envs.step(rng.integers(0, 3, (NUM_ENVS, SHORT.n_flights)))
            out += [obs["observation"].copy(), reward.copy()]
            _record(out, info)
            ended = terminated | truncated
            if ended.any():
                obs, info = envs.reset(options={"reset_mask": ended})
                out.append(obs["observation"].copy())
                _record(out, info)
        return out

    _assert_same(run(True), run(False))
