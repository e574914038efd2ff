"""The one plan (:mod:`uas_sep_env.stages.plan`): a stack given to the simulator with
``stages=``, the same stages as Gymnasium wrappers directly on the env (which hand them to the
simulator when built) and the same wrappers behind a user's pass-through wrapper (which run
them post hoc, in torch, on the rows they receive) agree bit for bit -- single env and vector
env, through autoresets and a partial reset, every observation, reward, done flag, report and
Remote ID entry -- with the sensing pass on and with every stage after it."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from torchrl.envs import Compose, Transform, TransformedEnv
from torchrl.envs.utils import check_env_specs

import uas_sep_env  # noqa: F401  (registers UASSep-v0)
from tests.stages.helpers import NUM_ENVS, SHORT, PassThrough, VectorPassThrough, all_post_hoc, assert_same, stage_of
from uas_sep_env.adapters.envs.gym_env import UASSepEnv
from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv
from uas_sep_env.adapters.envs.vector_env import UASSepVectorEnv
from uas_sep_env.filters.degradation import adversarial_observation
from uas_sep_env.keys import ACTION_KEY, OBSERVATION_KEY
from uas_sep_env.simulator.core import BatchedAirspace
from uas_sep_env.stages import StageTransform, StageWrapper, VectorStageWrapper, make_filter, make_threat
from uas_sep_env.stages.plan import StagePlan

MODES = ("given", "handed", "post_hoc")


def _record(out: list[np.ndarray], info: dict[str, Any]) -> None:
    for key in sorted(info):
        value = info[key]
        if key.startswith(("cbf", "_cbf", "predictive", "_predictive", "certified", "_certified", "remote_id")):
            values = value if isinstance(value, dict) else {"": value}
            out.extend(np.asarray(values[name]).copy() for name in sorted(values))


def _vector_stack(kinds: tuple[str, ...], mode: str, **options: Any) -> Any:
    stages = [stage_of(kind, vector=True) for kind in kinds]
    if mode == "given":
        return UASSepVectorEnv(NUM_ENVS, scenario=SHORT, stages=stages, **options)
    envs: Any = UASSepVectorEnv(NUM_ENVS, scenario=SHORT, **options)
    if mode == "post_hoc":
        envs = VectorPassThrough(envs)
    for stage in stages:
        envs = VectorStageWrapper(envs, stage)
    assert all_handed(envs) == (mode == "handed") or not kinds
    return envs


def all_handed(env: Any) -> bool:
    """Every stage wrapper of the stack handed its stage to the simulator."""
    handed = []
    while hasattr(env, "env"):
        if hasattr(env, "plan"):
            handed.append(env.plan is not None)
        env = env.env
    return bool(handed) and all(handed)


def _vector_run(kinds: tuple[str, ...], mode: str, steps: int = 110) -> list[np.ndarray]:
    envs = _vector_stack(kinds, mode)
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


def _single_stack(kinds: tuple[str, ...], mode: str) -> Any:
    stages = [stage_of(kind, vector=False) for kind in kinds]
    if mode == "given":
        return gym.make("UASSep-v0", scenario=SHORT, stages=stages)
    env: Any = gym.make("UASSep-v0", scenario=SHORT)
    if mode == "post_hoc":
        env = PassThrough(env)
    for stage in stages:
        env = StageWrapper(env, stage)
    assert all_handed(env) == (mode == "handed")
    return env


def _single_run(kinds: tuple[str, ...], mode: str, episodes: int = 2) -> list[np.ndarray]:
    env = _single_stack(kinds, mode)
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
          ("gauss_markov", "cbf", "weighted"), ("dropout", "observation", "cbf"),
          ("contamination", "cbf", "observation"), ("uniform", "observation", "cbf"), ("adversarial", "predictive"),
          ("adversarial", "observation", "certified"), ("certified_one_change", "cbf")]


@pytest.mark.parametrize("after_pass", [False, True], ids=["in-pass", "after-pass"])
@pytest.mark.parametrize("kinds", CHAINS)
def test_vector_env_stacks_agree(monkeypatch: pytest.MonkeyPatch, kinds: tuple[str, ...], after_pass: bool) -> None:
    with monkeypatch.context() as m:
        if after_pass:
            all_post_hoc(m)
        runs = {mode: _vector_run(kinds, mode) for mode in MODES}
    assert len(runs["given"]) > 300
    assert_same(runs["given"], runs["handed"])
    assert_same(runs["given"], runs["post_hoc"])
    bare = _vector_run((), "given")
    assert not all(np.array_equal(a, b) for a, b in zip(runs["given"], bare, strict=False))  # the stages did act


@pytest.mark.parametrize("kinds", CHAINS[:4] + CHAINS[-3:])
def test_single_env_stacks_agree(kinds: tuple[str, ...]) -> None:
    runs = {mode: _single_run(kinds, mode) for mode in MODES}
    assert_same(runs["given"], runs["handed"])
    assert_same(runs["given"], runs["post_hoc"])


def test_spaces_are_widened_and_reports_present() -> None:
    stages = [make_threat("adversarial", R=0.7), make_filter("action", R_max=0.6)]
    env = UASSepEnv(scenario=SHORT, stages=stages)
    wrapped = StageWrapper(StageWrapper(UASSepEnv(scenario=SHORT), stages[0]), stages[1])
    assert wrapped.plan is not None and wrapped.observation_space == wrapped.unwrapped.observation_space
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


def test_a_wrapper_above_a_simulator_with_stages_joins_its_plan() -> None:
    """A stage wrapper above an env built with stages sees that env's output and hands its
    stage to the same plan: equal to the all-wrapper stack."""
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

    assert_same(run(True), run(False))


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


class _Identity(Transform):
    """A user's transform that changes nothing (stage transforms behind it run post hoc)."""

    def _call(self, next_tensordict: Any) -> Any:
        return next_tensordict

    def _reset(self, tensordict: Any, tensordict_reset: Any) -> Any:
        return tensordict_reset


def _torch_run(kinds: tuple[str, ...], mode: str, steps: int = 130) -> Any:
    stages = [stage_of(kind, vector=True) for kind in kinds]
    if mode == "given":
        env: Any = UASSepTorchEnv(NUM_ENVS, scenario=SHORT, stages=stages, seed=5)
    else:
        front = [_Identity()] if mode == "post_hoc" else []
        env = TransformedEnv(UASSepTorchEnv(NUM_ENVS, scenario=SHORT, seed=5),
                             Compose(*front, *(StageTransform(s) for s in stages)))
    generator = torch.Generator().manual_seed(9)

    def policy(td: Any) -> Any:
        return td.set(ACTION_KEY, torch.randint(0, 3, (NUM_ENVS, SHORT.n_flights), generator=generator))

    rollout = env.rollout(steps, policy, break_when_any_done=False)
    if mode != "given":
        handed = [t.plan is not None for t in env.transform if isinstance(t, StageTransform)]
        assert handed == [mode == "handed"] * len(stages)
    return env, rollout


@pytest.mark.parametrize("kinds", [("adversarial", "cbf", "observation"), ("gauss_markov", "cbf", "weighted"),
                                   ("cbf", "exact"), ("uniform", "predictive")])
def test_torch_env_stacks_agree(kinds: tuple[str, ...]) -> None:
    env, given = _torch_run(kinds, "given")
    check_env_specs(env)
    assert bool(given.get(("next", "done")).any())  # through autoresets
    for mode in ("handed", "post_hoc"):
        transformed, stacked = _torch_run(kinds, mode)
        check_env_specs(transformed)
        keys = [("next", "agents", "observation"), ("next", "agents", "reward"), ("agents", "observation")]
        keys += [k for k in stacked.keys(True, True) if "cbf" in k or "predictive" in k or "remote_id" in k]
        assert len(keys) > 6
        for key in keys:
            a, b = given.get(key), stacked.get(key)
            assert a.dtype == b.dtype and a.shape == b.shape, key
            assert torch.equal(a.view(-1).view(torch.uint8) if a.is_floating_point() else a,
                               b.view(-1).view(torch.uint8) if b.is_floating_point() else b), (mode, key)


def test_torch_transform_in_front_takes_the_stages_back() -> None:
    """A foreign transform inserted in front of handed stage transforms: at the next reset the
    simulator runs no stage of theirs and they run post hoc (the same rows as a chain built
    that way); two transformed envs cannot share one base env's simulator."""
    base = UASSepTorchEnv(NUM_ENVS, scenario=SHORT, seed=5)
    env = TransformedEnv(base, Compose(StageTransform(make_threat("adversarial", R=0.6))))
    env.rollout(3)
    assert env.transform[0].plan is not None and len(base.airspace.stages.handed) == 1
    env.insert_transform(0, _Identity())
    rollout = env.rollout(20)
    assert env.transform[1].plan is None and base.airspace.stages.handed == ()
    truth = base.airspace.true_observation()
    last = rollout[("next", *OBSERVATION_KEY)][:, -1]
    assert not torch.equal(last, truth)  # degraded once, by the transform
    assert torch.equal(last, adversarial_observation(base.layout, truth, 0.6))
    shared = UASSepTorchEnv(NUM_ENVS, scenario=SHORT, seed=5)
    first = TransformedEnv(shared, Compose(StageTransform(make_threat("uniform", R=0.5))))
    first.reset()
    second = TransformedEnv(shared, Compose(StageTransform(make_threat("adversarial", R=0.6))))
    with pytest.raises(ValueError, match="base env of its own"):
        second.reset()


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
    assert_same(*out)


@pytest.mark.parametrize("kinds", [("adversarial", "cbf", "observation"), ("gauss_markov", "cbf")])
def test_vector_env_without_autoreset_equals_the_wrapper_stack(kinds: tuple[str, ...]) -> None:
    """``autoreset_mode="Disabled"``, ``max_episode_steps``, sub-envs restarted by
    ``reset_mask`` only (the same-step resets SB3 builds on)."""
    def run(given: bool) -> list[np.ndarray]:
        stages = [stage_of(kind, vector=True) for kind in kinds]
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

    assert_same(run(True), run(False))


def test_a_wrapper_hands_its_stage_once_and_the_env_below_is_the_stacks() -> None:
    """Built on the env, the wrapper hands its stage over: the env below returns the stack's
    output (its space widened) and needs a reset first; a second stack on the same env, or a
    wrapper on a stage wrapper of another stack, is refused; behind a user's wrapper it runs
    post hoc and the env below is untouched."""
    env = gym.make("UASSep-v0", scenario=SHORT)
    nominal_space = env.observation_space
    env.reset(seed=0)
    degraded = StageWrapper(env, make_threat("adversarial", R=0.5))
    assert degraded.plan is not None and env.observation_space == degraded.observation_space != nominal_space
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.ones(SHORT.n_flights, dtype=np.int64))
    with pytest.raises(ValueError, match="env of its own"):
        StageWrapper(env, make_filter("observation", R_max=0.5))
    filtered = StageWrapper(degraded, make_filter("observation", R_max=0.5))
    assert filtered.plan is degraded.plan and len(filtered.plan.handed) == 2
    with pytest.raises(ValueError, match="env of its own"):
        StageWrapper(degraded, make_filter("action", R_max=0.5))
    bare = gym.make("UASSep-v0", scenario=SHORT)
    space = bare.observation_space
    behind = StageWrapper(PassThrough(bare), make_threat("adversarial", R=0.5))
    assert behind.plan is None and bare.observation_space == space and bare.unwrapped.airspace.stages is None


def test_a_handed_plan_pickles() -> None:
    """A TorchRL env whose transforms handed their stages (the plan holds a weak reference to
    its owner) pickles; the copy's transforms hold the copy's plan and it continues exactly
    as the original (the simulator's host arrays and tensors share memory again)."""
    import pickle

    env = TransformedEnv(UASSepTorchEnv(2, scenario=SHORT, seed=1),
                         Compose(StageTransform(make_threat("adversarial", R=0.6)),
                                 StageTransform(make_filter("action", R_max=0.5))))
    td = env.reset()
    for _ in range(3):
        td[ACTION_KEY] = torch.ones(2, SHORT.n_flights, dtype=torch.long)
        td = env.step(td)["next"]
    copy = pickle.loads(pickle.dumps(env))
    assert copy.transform[0].plan is copy.base_env.airspace.stages is not env.base_env.airspace.stages
    runs = []
    for e, t in ((env, td), (copy, td.clone())):
        rows = []
        for _ in range(10):
            t[ACTION_KEY] = torch.full((2, SHORT.n_flights), 2, dtype=torch.long)
            t = e.step(t)["next"]
            rows.append(t[OBSERVATION_KEY].clone())
        runs.append(torch.stack(rows))
    assert torch.equal(*runs)
    assert torch.equal(copy.base_env.airspace.time_s, env.base_env.airspace.time_s)


class _Scribble(Transform):
    """A user's transform that overwrites, in place, the observation tensor it receives."""

    def _call(self, next_tensordict: Any) -> Any:
        next_tensordict.get(OBSERVATION_KEY).fill_(float("nan"))
        return next_tensordict

    def _reset(self, tensordict: Any, tensordict_reset: Any) -> Any:
        return self._call(tensordict_reset)


@pytest.mark.parametrize("kinds", [("uniform", "predictive"), ("exact", "cbf"), ("adversarial", "observation")])
def test_writing_into_the_handed_out_observation_changes_nothing(kinds: tuple[str, ...]) -> None:
    """The TorchRL env hands out the stack's observation uncopied where no stage after the pass
    keeps it (action stages keep only their assessment); a transform that writes into it
    changes no reward, report or state, through a partial reset, whichever stage runs after the
    pass."""
    def run(scribble: bool) -> list[torch.Tensor]:
        stages = [stage_of(kind, vector=True) for kind in kinds]
        base = UASSepTorchEnv(NUM_ENVS, scenario=SHORT, stages=stages, seed=5)
        env = TransformedEnv(base, _Scribble()) if scribble else base
        generator = torch.Generator().manual_seed(9)
        td, out = env.reset(), []
        for t in range(60):
            td[ACTION_KEY] = torch.randint(0, 3, (NUM_ENVS, SHORT.n_flights), generator=generator)
            td = env.step(td)["next"]
            out += [td.get(key).clone() for key in sorted(td.keys(True, True), key=str)
                    if "reward" in key or "cbf" in key or "predictive" in key]
            if t == 30:
                td = env.reset(td.set("_reset", torch.tensor([True, False, False, True]).unsqueeze(-1)))
        return [*out, base.airspace.position_m.clone(), base.airspace.true_observation()]

    plan = UASSepTorchEnv(NUM_ENVS, scenario=SHORT, stages=[stage_of(k, vector=True) for k in kinds]).airspace.stages
    assert plan.keeps_output == (kinds[1] == "exact" or kinds[0] == "exact")
    assert_same(run(False), run(True))
