"""Per-aircraft threat models in the simulator's sensing pass (issue 27 item 2): given to the
simulator (``BatchedAirspace(stages=StagePlan([...]))``, ``UASSep-v0`` / the vector env /
``UASSepTorchEnv`` with ``stages=[...]``) a model with a kernel form advances its state once
per step before the pass and the pass writes the rows under its errors; the results equal,
bit for bit, the same stage run after the step in torch (the reference) -- through resets,
partial resets and autoresets, observations and Remote ID broadcasts alike. The post-hoc
reference is forced by a foreign pass-through wrapper between the env and the stage (the stage
then runs on the rows it receives) or by giving the plan no sensing forms."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

import uas_sep_env  # noqa: F401  (registers UASSep-v0)
from tests.stages.helpers import NUM_ENVS, SHORT, PassThrough, VectorPassThrough, all_post_hoc
from uas_sep_env.adapters.envs.vector_env import UASSepVectorEnv
from uas_sep_env.scenario import Scenario
from uas_sep_env.simulator.core import BatchedAirspace
from uas_sep_env.stages import StageWrapper, VectorStageWrapper, make_threat
from uas_sep_env.stages.plan import StagePlan
from uas_sep_env.zones import Zone

ZONED = Scenario(name="zoned-short", routes=SHORT.routes, spawn_window_s=SHORT.spawn_window_s,
                 min_spawn_spacing_m=SHORT.min_spawn_spacing_m, time_limit_s=SHORT.time_limit_s,
                 zones=(Zone("canyon", "circle", 1.0, center=(0.0, 0.0), radius_m=600.0),))

MODELS = {
    "gauss_markov": lambda R: make_threat("gauss_markov", R=R, tau_s=20.0),
    "dropout": lambda R: make_threat("dropout", R=R, rate_per_s=0.08, outage_s=9.0),
    "dropout_dead_reckon": lambda R: make_threat("dropout", R=R, rate_per_s=0.08, outage_s=9.0, mode="dead_reckon"),
    "spoofing": lambda R: make_threat("spoofing", R=R, fraction=0.6, rate_mps=3.0),
    "heading": lambda R: make_threat("heading", R=R, kappa_heading_rad=0.5),
}
"""The models whose kernel form is bit-identical to their torch reference."""


def _bits(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x)
    return x.view(np.uint32 if x.dtype == np.float32 else np.uint64) if x.dtype.kind == "f" else x


def _assert_bits(a: list[np.ndarray], b: list[np.ndarray]) -> None:
    assert len(a) == len(b) and len(a) > 50
    for k, (x, y) in enumerate(zip(a, b, strict=True)):
        assert np.array_equal(_bits(x), _bits(y)), k


def _remote(out: list[np.ndarray], info: dict[str, Any]) -> None:
    for _, value in sorted(info.get("remote_id", {}).items()):
        out.append(np.asarray(value).copy())


def _single_run(model: str, given: bool, scenario: Scenario = SHORT) -> tuple[Any, list[np.ndarray]]:
    stage = MODELS[model](0.7)
    if given:
        env: Any = gym.make("UASSep-v0", scenario=scenario, stages=[stage])
    else:
        env = StageWrapper(PassThrough(gym.make("UASSep-v0", scenario=scenario)), stage)
    rng = np.random.default_rng(3)
    out: list[np.ndarray] = []
    for episode in range(3):
        obs, info = env.reset(seed=21 + episode % 2)  # the same seed twice: the state restarts all the same
        out.append(obs["observation"].copy())
        _remote(out, info)
        for _ in range(80):
            obs, reward, terminated, truncated, info = env.step(rng.integers(0, 3, scenario.n_flights))
            out += [obs["observation"].copy(), np.array([reward])]
            _remote(out, info)
            if terminated or truncated:
                break
    return env, out


@pytest.mark.parametrize("model", list(MODELS))
def test_single_env_in_the_pass_equals_the_stage_after_the_step(model: str) -> None:
    env, given = _single_run(model, given=True)
    assert env.unwrapped.airspace.stages.in_pass == (1 if env.unwrapped.airspace.kernel == "fused" else 0)
    _, reference = _single_run(model, given=False)
    _assert_bits(given, reference)


def test_zone_aware_models_in_the_pass_equal_the_reference() -> None:
    for model in ("gauss_markov", "dropout", "spoofing"):
        _assert_bits(_single_run(model, True, ZONED)[1], _single_run(model, False, ZONED)[1])


def _vector_run(model: str, given: bool, R: Any, steps: int = 120) -> list[np.ndarray]:
    stage = MODELS[model](R)
    if given:
        envs: Any = UASSepVectorEnv(NUM_ENVS, scenario=SHORT, stages=[stage])
    else:
        envs = VectorStageWrapper(VectorPassThrough(UASSepVectorEnv(NUM_ENVS, scenario=SHORT)), stage)
    rng = np.random.default_rng(5)
    obs, info = envs.reset(seed=9)
    out = [obs["observation"].copy()]
    _remote(out, info)
    for t in range(steps):  # SHORT's 60 s episodes: every sub-env autoresets along the way
        obs, reward, terminated, truncated, info = envs.step(rng.integers(0, 3, (NUM_ENVS, SHORT.n_flights)))
        out += [obs["observation"].copy(), reward.copy(), terminated | truncated]
        _remote(out, info)
        if t in (30, 75):  # partial resets
            obs, info = envs.reset(options={"reset_mask": np.array([True, False, t == 75, True])})
            out.append(obs["observation"].copy())
            _remote(out, info)
    return out


@pytest.mark.parametrize("model", list(MODELS))
def test_vector_env_in_the_pass_equals_the_stage_after_the_step(model: str) -> None:
    R = torch.tensor([0.3, 0.9, 0.6, 0.0])  # per row; R = 0 is the identity
    given = _vector_run(model, True, R)
    _assert_bits(given, _vector_run(model, False, R))
    bare = _vector_run(model, True, 0.0)
    assert not all(np.array_equal(a, b) for a, b in zip(given, bare, strict=False))  # the model did act


def _airspace_run(model: str, post_hoc: bool, monkeypatch: pytest.MonkeyPatch) -> list[torch.Tensor]:
    with monkeypatch.context() as m:
        if post_hoc:
            all_post_hoc(m)
        airspace = BatchedAirspace(SHORT, num_envs=5,
                                   stages=StagePlan([MODELS[model](torch.tensor([0.2, 0.5, 0.8, 1.0, 0.4]))]))
        airspace.seed([4, 5, 6, 7, 8])
        assert airspace.stages.in_pass == (0 if post_hoc or airspace.kernel != "fused" else 1)
        generator = torch.Generator().manual_seed(2)
        out = [airspace.reset().observation.clone()]
        for t in range(150):
            restart = (airspace.time_s >= SHORT.time_limit_s - 1) | (torch.arange(5) == t % 7)
            result = airspace.step(torch.randint(0, 3, (5, SHORT.n_flights), generator=generator),
                                   restart=restart if t % 3 == 0 else None)
            out += [result.observation.clone(), *(v.clone() for _, v in sorted(result.remote_id.items()))]
            if t % 40 == 20:
                out.append(airspace.reset(torch.tensor([False, True, True, False, False])).observation.clone())
    return out


@pytest.mark.parametrize("model", list(MODELS))
def test_simulator_plan_in_the_pass_equals_the_plan_after_the_pass(model: str,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    given = _airspace_run(model, False, monkeypatch)
    reference = _airspace_run(model, True, monkeypatch)
    _assert_bits([x.numpy() for x in given], [x.numpy() for x in reference])


def test_torch_env_in_the_pass_equals_the_stage_after_the_step(monkeypatch: pytest.MonkeyPatch) -> None:
    from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv
    from uas_sep_env.keys import ACTION_KEY

    def run(post_hoc: bool) -> Any:
        with monkeypatch.context() as m:
            if post_hoc:
                all_post_hoc(m)
            env = UASSepTorchEnv(NUM_ENVS, scenario=SHORT, seed=5, stages=[MODELS["dropout"](0.8)])
            generator = torch.Generator().manual_seed(9)

            def policy(td: Any) -> Any:
                return td.set(ACTION_KEY, torch.randint(0, 3, (NUM_ENVS, SHORT.n_flights), generator=generator))

            return env.rollout(140, policy, break_when_any_done=False)

    given, reference = run(False), run(True)
    assert bool(given.get(("next", "done")).any())  # through autoresets
    keys = [k for k in reference.keys(True, True) if "observation" in k or "remote_id" in k]
    assert len(keys) >= 3
    for key in keys:
        a, b = given.get(key), reference.get(key)
        assert torch.equal(a.view(torch.int32) if a.dtype == torch.float32 else a,
                           b.view(torch.int32) if b.dtype == torch.float32 else b), key


@pytest.mark.parametrize("limit", [0, 10**9], ids=["torch", "compiled"])
def test_velocity_errors_in_the_pass_equal_the_reference(limit: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """A velocity error that is not zero (every aircraft under ``sigma_speed_mps > 0``) is
    shown through float64 trigonometry, by the compiled scalar function or, beyond
    ``COMPILED_SHOWN_LIMIT`` aircraft, the reference's torch function (both paths forced
    here); the compiled advance skips only the round trips that give the truth back bit for
    bit."""
    monkeypatch.setattr("uas_sep_env.stages.threats._aircraft.COMPILED_SHOWN_LIMIT", limit)

    def run(given: bool) -> list[np.ndarray]:
        stage = make_threat("gauss_markov", R=0.7, sigma_speed_mps=1.5, tau_s=20.0)
        env: Any = (gym.make("UASSep-v0", scenario=SHORT, stages=[stage]) if given
                    else StageWrapper(PassThrough(gym.make("UASSep-v0", scenario=SHORT)), stage))
        rng = np.random.default_rng(3)
        out = []
        for episode in range(3):
            obs, info = env.reset(seed=21 + episode)
            out.append(obs["observation"].copy())
            _remote(out, info)
            for _ in range(80):
                obs, _, terminated, truncated, info = env.step(rng.integers(0, 3, SHORT.n_flights))
                out.append(obs["observation"].copy())
                _remote(out, info)
                if terminated or truncated:
                    break
        return out

    _assert_bits(run(True), run(False))


def test_a_gradient_or_an_unsupported_setting_runs_after_the_pass() -> None:
    """A model without a kernel form for its settings, or an intensity that needs a gradient,
    runs in torch after the pass (the plan does not take it), with the same contract."""
    hide = UASSepVectorEnv(2, scenario=SHORT, stages=[make_threat("heading", R=0.5, mode="hide_danger")])
    assert hide.airspace.stages.in_pass == 0
    R = torch.tensor([0.4, 0.6], requires_grad=True)
    graded = UASSepVectorEnv(2, scenario=SHORT, stages=[make_threat("gauss_markov", R=R)])
    assert graded.airspace.stages.in_pass == 0


@pytest.mark.parametrize("model", list(MODELS))
def test_float64_rows_in_the_pass_are_within_an_ulp_or_two_of_the_reference(model: str,
                                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """In float64 rows no float32 rounding hides the last bit of the float64 trigonometry (the
    C library's in the pass, torch's in the reference, each within one ulp), so a shown speed
    or heading may differ by an ulp or two; positions and the processes themselves are exact."""
    def run(post_hoc: bool) -> list[torch.Tensor]:
        with monkeypatch.context() as m:
            if post_hoc:
                all_post_hoc(m)
            airspace = BatchedAirspace(SHORT, num_envs=3, dtype=torch.float64, stages=StagePlan([MODELS[model](0.7)]))
        airspace.seed([1, 2, 3])
        out = [airspace.reset().observation.clone()]
        generator = torch.Generator().manual_seed(0)
        for _ in range(120):
            result = airspace.step(torch.randint(0, 3, (3, SHORT.n_flights), generator=generator),
                                   restart=airspace.time_s >= SHORT.time_limit_s - 1)
            out.append(result.observation.clone())
        return out

    for given, reference in zip(run(False), run(True), strict=True):
        assert given.dtype == torch.float64
        spacing = np.spacing(np.abs(reference.numpy()))
        assert (np.abs(given.numpy() - reference.numpy()) <= 2 * spacing).all()


@pytest.mark.parametrize("model", ["heading", "dropout", "spoofing"])
def test_filters_in_the_pass_after_a_per_aircraft_model_equal_the_stack_after_the_step(
        model: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """The observation and CBF filters join the pass after the model and read the headings it
    shows (every aircraft's, under a heading bias): the rows, the filtered actions and the
    reports equal the whole stack run after the step."""
    from uas_sep_env.stages import make_filter

    def run(post_hoc: bool) -> list[np.ndarray]:
        with monkeypatch.context() as m:
            if post_hoc:
                all_post_hoc(m)
            stages = [MODELS[model](torch.tensor([0.9, 0.5, 1.0, 0.3])), make_filter("observation", R_max=0.5),
                      make_filter("action", R_max=0.5)]
            envs = UASSepVectorEnv(NUM_ENVS, scenario=SHORT, stages=stages)
        assert envs.airspace.stages.in_pass == (0 if post_hoc or envs.airspace.kernel != "fused" else 3)
        rng = np.random.default_rng(6)
        obs, _ = envs.reset(seed=2)
        out = [obs["observation"].copy()]
        for _ in range(100):
            obs, reward, terminated, truncated, info = envs.step(rng.integers(0, 3, (NUM_ENVS, SHORT.n_flights)))
            out += [obs["observation"].copy(), reward.copy(), info["cbf"]["filtered_action"].copy(),
                    info["cbf"]["min_barrier"].copy()]
        return out

    _assert_bits(run(False), run(True))


@pytest.mark.parametrize("model", list(MODELS))
def test_a_copied_model_keeps_its_state_tensors_views_of_the_pass_arrays(model: str) -> None:
    """Pickled mid-episode, a model's state tensors are views of the copy's pass arrays again
    (a copied tensor would not share its array's memory, so the copy's broadcasts and its
    torch methods would read a state the pass no longer moves)."""
    import pickle

    envs = UASSepVectorEnv(NUM_ENVS, scenario=SHORT, stages=[MODELS[model](0.8)])
    rng = np.random.default_rng(0)
    envs.reset(seed=4)
    for _ in range(25):
        envs.step(rng.integers(0, 3, (NUM_ENVS, SHORT.n_flights)))
    stage = envs.airspace.stages.stages[0]
    copy = pickle.loads(pickle.dumps(stage))
    assert copy._pass is not stage._pass and copy._pass.arrays.keys() == stage._pass.arrays.keys()
    for name, array in copy._pass.arrays.items():
        assert np.array_equal(array, stage._pass.arrays[name])
        assert getattr(copy, name).data_ptr() == torch.from_numpy(array).data_ptr(), name


def test_a_model_that_reads_the_rows_before_the_pass_fails_loudly() -> None:
    """Before the pass there are no rows yet: a model whose errors read them, but that still
    says it runs in the pass, gets rows of no columns and an error, not the last step's rows."""
    from uas_sep_env.stages.threats._aircraft import AircraftErrorStage

    class ReadsRows(AircraftErrorStage):
        def __init__(self, R: Any, **params: Any) -> None:
            super().__init__(R, **params)
            self._record(R=self.R)

        def _restart(self, rows: torch.Tensor, ctx: Any) -> None:
            pass

        def errors(self, ctx: Any) -> dict[str, torch.Tensor]:
            ctx.pairs()
            return {"position_error": torch.zeros(ctx.batch, ctx.num_aircraft, 2)}

    envs = UASSepVectorEnv(2, scenario=SHORT, stages=[ReadsRows(0.5)])
    with pytest.raises(ValueError, match="observation must have shape"):
        envs.reset(seed=0)
