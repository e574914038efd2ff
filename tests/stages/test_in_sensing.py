"""A threat stage run inside the simulator's sensing pass (:mod:`uas_sep_env.sensing_threat`,
:mod:`uas_sep_env.stages._in_sensing`): the rows equal the post-hoc stage's bit for bit in
every adapter, the sensing pass really does the work, and it does only where nothing can
tell the difference."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import Compose, Transform, TransformedEnv

import uas_sep_env  # noqa: F401  (registers UASSep-v0)
from tests.conftest import QUICK
from tests.stages.helpers import ShiftIntruders, random_traffic
from uas_sep_env import UASSepTorchEnv, sensing_kernel
from uas_sep_env.core import BatchedAirspace
from uas_sep_env.filters import pair_kernel
from uas_sep_env.filters.degradation import adversarial_observation, contaminated_observation, uniform_observation
from uas_sep_env.filters.fused import adversarial_row_rates, per_row
from uas_sep_env.keys import ACTION_KEY, OBSERVATION_KEY
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.rng import combine
from uas_sep_env.sensing import sense
from uas_sep_env.sensing_threat import HeadingDirections, SensingThreat
from uas_sep_env.stages import StageTransform, make_filter, make_threat
from uas_sep_env.stages import _in_sensing as in_sensing
from uas_sep_env.stages.gym import StageWrapper
from uas_sep_env.stages.threats.adversarial import AdversarialDegradation
from uas_sep_env.stages.threats.contamination import ContaminationDegradation
from uas_sep_env.stages.threats.uniform import UniformDegradation
from uas_sep_env.stages.vector import VectorStageWrapper

pytestmark = pytest.mark.skipif(not sensing_kernel.AVAILABLE, reason="the sensing pass is the fused kernel")

SHORT = dataclasses.replace(QUICK, time_limit_s=60)
"""Crossing traffic within seconds, episodes of 60 s: rows reset in mid-run."""



@pytest.fixture
def post_hoc_calls(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Counts the post-hoc threat kernels' calls (adversarial and contamination; uniform)."""
    calls: list[int] = []
    for name in ("adversarial_pairs", "uniform_pairs"):
        original = getattr(pair_kernel, name)

        def counted(*args, _original=original, **kwargs):  # type: ignore[no-untyped-def]
            calls.append(1)
            return _original(*args, **kwargs)

        monkeypatch.setattr(pair_kernel, name, counted)
    return calls


def _post_hoc(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(in_sensing, "threat_of", lambda stage, airspace: None)


# ----------------------------------------------------------------------------- the kernel
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("adversary", ["hide_danger", "show_danger"])
def test_sensing_pass_writes_the_post_hoc_rows(dtype: torch.dtype, adversary: str) -> None:
    """On random traffic (per-row R, a row without traffic, aircraft sharing an east or a north
    coordinate, so signs of zero matter) the rows sensed under the threat equal the true rows
    degraded afterwards, by the fused kernel and by the torch reference."""
    position, active, own = random_traffic(dtype, seed=7)
    b = position.shape[0]
    stage = AdversarialDegradation(R=torch.tensor([0.0, 0.3, 0.75, 1.0, 0.5]), adversary=adversary,
                                   alpha_s=torch.tensor([5.0, 2.0, 5.0, 9.0, 1.0]))
    threat = stage.sensing_threat(b, dtype)
    layout = ObservationLayout(sensing_range_m=2500.0)
    truth = sense(layout, position, active, own, "fused")
    cos, sin = HeadingDirections().of(own[1].numpy(), whole_batch=False)
    kernel_threat = (*threat.kernel_arguments(None, lambda salt: pytest.fail("no draws")), cos, sin, threat.hide)
    sensed = sense(layout, position, active, own, "fused", threat=kernel_threat)
    assert int(truth.observation[..., 8::5].sum()) > 40  # many filled slots
    for kernel in ("fused", "torch"):
        expected = adversarial_observation(layout, truth.observation.clone(), stage.R, adversary=adversary,
                                           alpha_s=stage.alpha_s, kernel=kernel)
        assert torch.equal(sensed.observation, expected)
        assert torch.equal(torch.signbit(sensed.observation), torch.signbit(expected))
    # Everything but the rows is the truth's.
    assert torch.equal(sensed.intruder_ids, truth.intruder_ids)
    assert torch.equal(sensed.nearest_m, truth.nearest_m)
    for field in ("row", "own_slot", "intruder_slot", "separation_sq_m2", "rank"):
        assert torch.equal(getattr(sensed.pairs, field), getattr(truth.pairs, field))


def test_coefficients_round_as_the_post_hoc_kernel() -> None:
    """A number, a 0-d tensor and a (B,) tensor give the coefficients the post-hoc kernel uses."""
    for R in (0.3, torch.tensor(0.3), torch.full((4,), 0.3)):
        rates = adversarial_row_rates(R, 60.0, 2.0, True, 4, torch.float32)
        assert rates.dtype == np.float32 and rates.shape == (3, 4)
        assert np.array_equal(rates[0], np.full(4, np.float32(2.0 * (0.3 * 60.0))))
        assert np.array_equal(per_row(5.0, "alpha_s", 4, torch.float32), np.full(4, np.float32(5.0)))
    with pytest.raises(ValueError, match="R"):
        adversarial_row_rates(torch.ones(3), 60.0, 2.0, True, 4, torch.float32)


@pytest.mark.parametrize("adversary", ["hide_danger", "show_danger"])
def test_contamination_draws_per_aircraft_as_the_post_hoc_kernel(adversary: str) -> None:
    """The per-aircraft rates drawn while sensing degrade each row exactly as the post-hoc
    kernel's per-pair draws do (same stream base, same hits)."""
    g = torch.Generator().manual_seed(3)
    b, n = 4, 16
    position = (torch.rand(b, n, 2, generator=g) * 3000.0).round()
    active = torch.rand(b, n, generator=g) < 0.9
    own = (torch.rand(b, n, generator=g) * 30.0 + 7.5, (torch.rand(b, n, generator=g) * 2.0 - 1.0) * torch.pi,
           torch.rand(b, n, generator=g) * 9000.0, torch.zeros(b, n))
    stage = ContaminationDegradation(R=torch.tensor([0.0, 0.4, 0.8, 1.0]), adversary=adversary)
    threat = stage.sensing_threat(b, torch.float32)
    key, step = torch.arange(b, dtype=torch.long) * 977 + 5, torch.full((b,), 42, dtype=torch.long)
    layout = ObservationLayout(sensing_range_m=2500.0)
    truth = sense(layout, position, active, own, "fused")
    cos, sin = HeadingDirections().of(own[1].numpy(), whole_batch=False)

    def base(salt: int) -> np.ndarray:
        return combine(combine(key, salt), step).numpy()

    mode, rates, draw_base, kappa, alpha = threat.kernel_arguments(None, base)
    assert np.array_equal(draw_base, base(stage.stream_salt)) and kappa == (60.0, 2.0)
    sensed = sense(layout, position, active, own, "fused", threat=(mode, rates, draw_base, kappa, alpha, cos, sin,
                                                                   threat.hide))
    degraded = 0
    for kernel in ("fused", "torch"):
        expected = contaminated_observation(layout, truth.observation.clone(), stage.R,
                                            key=combine(key, stage.stream_salt), step=step,
                                            adversary=adversary, kernel=kernel)
        assert torch.equal(sensed.observation, expected)
        degraded = int((expected != truth.observation).any(-1).sum())
    assert 0 < degraded < int(active.sum())  # some rows hit, some not


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_uniform_noise_drawn_while_sensing_equals_the_post_hoc_model(dtype: torch.dtype) -> None:
    """The uniform model's 4 draws per flying aircraft and 3 per pair, made while sensing, give
    the rows the post-hoc model gives (fused kernel and torch reference)."""
    g = torch.Generator().manual_seed(11)
    b, n = 4, 16
    position = (torch.rand(b, n, 2, generator=g, dtype=torch.float64) * 3000.0).round().to(dtype)
    active = torch.rand(b, n, generator=g) < 0.85
    own = tuple(x.to(dtype) for x in (torch.rand(b, n, generator=g) * 30.0 + 7.5,
                                      (torch.rand(b, n, generator=g) * 2.0 - 1.0) * torch.pi,
                                      torch.rand(b, n, generator=g) * 9000.0, torch.zeros(b, n)))
    stage = UniformDegradation(R=torch.tensor([0.0, 0.4, 0.8, 1.0]))
    threat = stage.sensing_threat(b, dtype)
    key, step = torch.arange(b, dtype=torch.long) * 31 + 2, torch.full((b,), 7, dtype=torch.long)

    def base(salt: int) -> np.ndarray:
        return combine(combine(key, salt), step).numpy()

    layout = ObservationLayout(sensing_range_m=2500.0)
    truth = sense(layout, position, active, own, "fused")
    empty = np.zeros((0, 0), truth.observation.numpy().dtype)
    sensed = sense(layout, position, active, own, "fused",
                   threat=(*threat.kernel_arguments(None, base), empty, empty, threat.hide))
    for kernel in ("fused", "torch"):
        expected = uniform_observation(layout, truth.observation.clone(), stage.R, key=combine(key, stage.stream_salt),
                                       step=step, active=active, kernel=kernel)
        assert torch.equal(sensed.observation, expected)
    assert not torch.equal(sensed.observation, truth.observation)


def test_sensing_threat_validates_its_arrays() -> None:
    rates3, alpha = np.zeros((3, 4), np.float32), np.full(4, 5.0, np.float32)
    with pytest.raises(ValueError, match="model must be one of"):
        SensingThreat("gaussian", rates3, True, None, alpha=alpha)
    with pytest.raises(ValueError, match=r"adversarial model must be a \(3, B\)"):
        SensingThreat("adversarial", np.zeros((2, 4), np.float32), True, None, alpha=alpha)
    with pytest.raises(TypeError, match="float32 or float64"):
        SensingThreat("adversarial", rates3.astype(np.int64), True, None, alpha=alpha)
    with pytest.raises(ValueError, match="alpha is required"):
        SensingThreat("adversarial", rates3, True, None)
    with pytest.raises(ValueError, match="alpha is unused"):
        SensingThreat("uniform", np.zeros((2, 4), np.float32), True, None, alpha=alpha, salt=1)
    with pytest.raises(ValueError, match="salt is required"):
        SensingThreat("contamination", np.zeros((1, 4), np.float32), True, None, alpha=alpha)
    with pytest.raises(ValueError, match=r"alpha must be a \(4,\)"):
        SensingThreat("adversarial", rates3, True, None, alpha=np.zeros(3, np.float32))
    a = SensingThreat("adversarial", rates3, True, "s", alpha=alpha)
    assert a.matches(SensingThreat("adversarial", rates3.copy(), True, "s", alpha=alpha.copy()))
    assert not a.matches(SensingThreat("adversarial", rates3, True, "other", alpha=alpha))
    assert not a.matches(SensingThreat("adversarial", rates3, False, "s", alpha=alpha))
    assert not a.matches(SensingThreat("adversarial", rates3 + 1, True, "s", alpha=alpha))
    assert not a.matches(SensingThreat("adversarial", rates3, True, "s", alpha=alpha + 1))
    c = SensingThreat("contamination", rates3[:1], True, "s", alpha=alpha, salt=1, kappa=(60.0, 2.0))
    assert not a.matches(c) and not c.matches(a) and not c.matches(None)
    assert c.matches(SensingThreat("contamination", rates3[:1].copy(), True, "s", alpha=alpha, salt=1,
                                   kappa=(60.0, 2.0)))
    assert not c.matches(SensingThreat("contamination", rates3[:1], True, "s", alpha=alpha, salt=2,
                                       kappa=(60.0, 2.0)))
    assert not c.matches(SensingThreat("contamination", rates3[:1], True, "s", alpha=alpha, salt=1,
                                       kappa=(30.0, 2.0)))


def test_heading_directions_recompute_only_what_changed() -> None:
    heading = np.linspace(-3.0, 3.0, 60, dtype=np.float32).reshape(3, 20)
    directions = HeadingDirections()
    directions.of(heading, whole_batch=True)
    heading = heading.copy()
    heading[1, 4] = 0.123
    heading[2, 0] = np.nan
    cos, sin = directions.of(heading, whole_batch=True)
    assert np.array_equal(cos, torch.cos(torch.from_numpy(heading)).numpy(), equal_nan=True)
    assert np.array_equal(sin, torch.sin(torch.from_numpy(heading)).numpy(), equal_nan=True)


# ----------------------------------------------------------------------------- the simulator
def test_simulator_applies_a_threat_only_while_set_and_records_rows() -> None:
    airspace = BatchedAirspace(QUICK, num_envs=3)
    airspace.reset()
    stage = AdversarialDegradation(R=0.5)
    threat = stage.sensing_threat(3, torch.float32)
    hold = torch.ones(3, airspace.n_flights, dtype=torch.long)
    for _ in range(20):
        airspace.step(hold)
    assert not airspace.rows_sensed_under(threat).any() and airspace.rows_sensed_under(None).all()
    assert airspace.sense_under(threat)
    airspace.step(hold)
    assert airspace.rows_sensed_under(threat).all()
    truth = airspace.true_observation()
    assert not torch.equal(truth, airspace.observation)
    assert torch.equal(adversarial_observation(airspace.layout, truth, 0.5), airspace.observation)
    airspace.sense_under(None)
    airspace.reset(torch.tensor([False, True, False]))  # a reset row sensed without it
    assert airspace.rows_sensed_under(threat).tolist() == [True, False, True]
    airspace.step(hold)
    assert not airspace.rows_sensed_under(threat).any()
    assert torch.equal(airspace.true_observation(), airspace.observation)
    with pytest.raises(ValueError, match="covers 4 rows"):
        airspace.sense_under(stage.sensing_threat(4, torch.float32))
    assert not BatchedAirspace(QUICK, kernel="torch").sense_under(
        stage.sensing_threat(1, torch.float32))


# ----------------------------------------------------------------------------- adapters
def _torch_rollout(transforms: list[Transform], steps: int = 70, R: object = 0.6
                   ) -> tuple[list[torch.Tensor], TransformedEnv]:
    """Random steps with a short time limit, so rows reset mid-run (collector-style partial
    resets through ``step_and_maybe_reset``)."""
    base = UASSepTorchEnv(num_envs=3, scenario=SHORT, seed=5)
    env = TransformedEnv(base, Compose(*transforms))
    g = torch.Generator().manual_seed(1)
    td = env.reset()
    out = [td[OBSERVATION_KEY].clone()]
    shape = env.full_action_spec[ACTION_KEY].shape
    for _ in range(steps):
        td[ACTION_KEY] = torch.randint(0, 3, shape, generator=g)
        _, td = env.step_and_maybe_reset(td)
        out.append(td[OBSERVATION_KEY].clone())
    return out, env


def _threat_transform(R: object = 0.6, model: str = "adversarial") -> StageTransform:
    return StageTransform(make_threat(model, R=R))


@pytest.mark.parametrize("model", ["adversarial", "contamination", "uniform"])
def test_torchrl_in_sensing_equals_post_hoc(monkeypatch: pytest.MonkeyPatch, post_hoc_calls: list[int],
                                            model: str) -> None:
    """Alone and in front of the filters, through partial resets: the same rows, and the
    threat's post-hoc kernel never runs."""
    for stack in ([_threat_transform(model=model)],
                  [_threat_transform(model=model), StageTransform(make_filter("action", R_max=0.6)),
                   StageTransform(make_filter("observation", R_max=0.6))]):
        fused, env = _torch_rollout(stack)
        assert not post_hoc_calls and env.base_env.airspace.sensing_plan is None
        with monkeypatch.context() as m:
            _post_hoc(m)
            rebuilt = [StageTransform(t.stage) for t in stack]
            reference, _ = _torch_rollout(rebuilt)
        assert len(post_hoc_calls) > 70
        post_hoc_calls.clear()
        for a, b in zip(fused, reference, strict=True):
            assert torch.equal(a, b)


def test_torchrl_per_row_tensor_edited_in_place(post_hoc_calls: list[int]) -> None:
    """A (B,) intensity edited in place between steps is honoured (the sensing form is rebuilt)."""
    R = torch.tensor([0.2, 0.5, 0.9])
    env = TransformedEnv(UASSepTorchEnv(num_envs=3, seed=2), _threat_transform(R))
    stage = env.transform.stage
    td = env.reset()
    for step in range(30):
        if step == 15:
            stage.R.mul_(0.5)
        td[ACTION_KEY] = torch.ones(3, env.base_env.n_flights, dtype=torch.long)
        td = env.step(td)["next"]
        truth = env.base_env.airspace.true_observation()
        expected = adversarial_observation(env.base_env.layout, truth, stage.R, kernel="torch")
        assert torch.equal(td[OBSERVATION_KEY], expected)
    assert not post_hoc_calls


def test_torchrl_not_first_or_not_vouched_runs_post_hoc(post_hoc_calls: list[int]) -> None:
    """Behind a foreign transform, the threat cannot run in the sensing pass (it must see the
    shifted rows); a subclass that changes the transform does not inherit the sensing form."""
    shifted, env = _torch_rollout([ShiftIntruders(), _threat_transform()], steps=5)
    assert len(post_hoc_calls) == 6
    truth = env.base_env.airspace.true_observation()
    assert torch.equal(env.base_env.airspace.observation, truth)

    class Tweaked(AdversarialDegradation):
        def transform(self, ctx):  # type: ignore[no-untyped-def]
            return super().transform(ctx) + 0.0

    assert in_sensing.threat_of(Tweaked(R=0.5), env.base_env.airspace) is None
    assert in_sensing.threat_of(AdversarialDegradation(R=torch.tensor(0.5, requires_grad=True)),
                                env.base_env.airspace) is None


def test_base_env_used_directly_sees_the_truth() -> None:
    env = TransformedEnv(UASSepTorchEnv(num_envs=2, seed=3), _threat_transform())
    env.rollout(5)
    assert env.base_env.airspace.sensing_plan is None
    td = env.base_env.rollout(3)
    truth = env.base_env.airspace.true_observation()
    assert torch.equal(td[("next", *OBSERVATION_KEY)][:, -1], truth)


def _gym_rollout(wrap, steps: int = 150, seed: int = 4) -> list[np.ndarray]:  # type: ignore[no-untyped-def]
    env = wrap(gym.make("UASSep-v0", scenario=SHORT))
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(0)
    out = [obs["observation"].copy()]
    for _ in range(steps):
        obs, _, terminated, truncated, _ = env.step(rng.integers(0, 3, env.unwrapped.n_flights))
        out.append(obs["observation"].copy())
        if terminated or truncated:
            obs, _ = env.reset()
            out.append(obs["observation"].copy())
    return out


def test_gym_in_sensing_equals_post_hoc(monkeypatch: pytest.MonkeyPatch, post_hoc_calls: list[int]) -> None:
    """Contamination on the simulator runs in the sensing pass; the adversarial model stacked
    on it cannot (it must see the contaminated rows) and runs post hoc, then the filter."""
    def wrap(env):  # type: ignore[no-untyped-def]
        threats = StageWrapper(StageWrapper(env, make_threat("contamination", R=0.5)),
                               make_threat("adversarial", R=0.3))
        return StageWrapper(threats, make_filter("observation", R_max=0.7))

    fused = _gym_rollout(wrap)
    outer_only = len(post_hoc_calls)
    # one post-hoc threat per observation, and both threats post hoc on the env checker's one
    # checked reset and step (it then sees the simulator's own output: stages/_in_sensing.checks_pending)
    assert outer_only == len(fused) + 2
    post_hoc_calls.clear()
    _post_hoc(monkeypatch)
    reference = _gym_rollout(wrap)
    assert len(post_hoc_calls) == 2 * len(fused)
    for a, b in zip(fused, reference, strict=True):
        assert np.array_equal(a, b)


def test_gym_behind_a_foreign_wrapper_runs_post_hoc(post_hoc_calls: list[int]) -> None:
    env = StageWrapper(gym.wrappers.TransformObservation(gym.make("UASSep-v0"), lambda o: o,
                                                         gym.make("UASSep-v0").observation_space),
                       make_threat("adversarial", R=0.7))
    env.reset(seed=1)
    env.step(np.ones(env.unwrapped.n_flights, dtype=np.int64))
    assert len(post_hoc_calls) == 2


def _vector_rollout(model: str, steps: int = 60) -> list[np.ndarray]:
    envs = VectorStageWrapper(gym.make_vec("UASSep-v0", num_envs=3, vectorization_mode="vector_entry_point",
                                           scenario=SHORT), make_threat(model, R=0.6))
    obs, _ = envs.reset(seed=9)
    rng = np.random.default_rng(2)
    out = [obs["observation"].copy()]
    for step in range(steps):
        if step == 20:
            obs, _ = envs.reset(options={"reset_mask": np.array([False, True, False])})
            out.append(obs["observation"].copy())
        obs, *_ = envs.step(rng.integers(0, 3, (3, envs.unwrapped.n_flights)))
        out.append(obs["observation"].copy())
    return out


@pytest.mark.parametrize("model", ["adversarial", "contamination", "uniform"])
def test_vector_in_sensing_equals_post_hoc(monkeypatch: pytest.MonkeyPatch, post_hoc_calls: list[int],
                                           model: str) -> None:
    """Through autoresets (60 s episodes) and a partial reset."""
    fused = _vector_rollout(model)
    assert not post_hoc_calls
    _post_hoc(monkeypatch)
    reference = _vector_rollout(model)
    assert post_hoc_calls
    for a, b in zip(fused, reference, strict=True):
        assert np.array_equal(a, b)


def test_rows_sensed_without_the_threat_get_the_post_hoc_stage() -> None:
    """Rows the simulator wrote as the truth (reset outside the adapter) are degraded post hoc,
    the others kept: the result equals the stage on the truth."""
    airspace = BatchedAirspace(QUICK, num_envs=3)
    airspace.reset()
    stage = AdversarialDegradation(R=0.5)
    threat = stage.sensing_threat(3, torch.float32)
    hold = torch.ones(3, airspace.n_flights, dtype=torch.long)
    airspace.sense_under(threat)
    for _ in range(20):
        airspace.step(hold)
    airspace.sense_under(None)
    airspace.reset(torch.tensor([True, False, False]))
    from uas_sep_env.stages._env_context import env_context

    ctx = env_context(airspace, airspace.observation, airspace.active, airspace.layout, owned=True)
    out = in_sensing.stage_rows(stage, ctx, threat, airspace)
    assert torch.equal(out, adversarial_observation(airspace.layout, airspace.true_observation(), 0.5))


@pytest.mark.parametrize("model", ["adversarial", "contamination", "uniform"])
def test_sensing_pass_hands_its_pairs_to_the_filters(monkeypatch: pytest.MonkeyPatch, gathers: list[int],
                                                     model: str) -> None:
    """In front of the CBF and observation filters the sensing pass records the pairs it
    wrote, and neither filter gathers (the rows equal the post-hoc chain's, tested above);
    alone, nothing is recorded. (The filters run post hoc here; their own sensing form is
    tested in test_in_sensing_filters.py.)"""
    monkeypatch.setattr(in_sensing, "filter_of", lambda stage, airspace: None)
    stack = [_threat_transform(model=model), StageTransform(make_filter("action", R_max=0.6)),
             StageTransform(make_filter("observation", R_max=0.6))]
    fused, env = _torch_rollout(stack, steps=30)
    assert len(gathers) == 1  # the reset's rows (a reset records nothing); no step gathers
    gathers.clear()
    with monkeypatch.context() as m:
        _post_hoc(m)
        reference, _ = _torch_rollout([StageTransform(t.stage) for t in stack], steps=30)
    assert len(gathers) == 31  # the post-hoc threat gathers once per observation
    for a, b in zip(fused, reference, strict=True):
        assert torch.equal(a, b)
    _, alone = _torch_rollout([_threat_transform(model=model)], steps=3)
    assert alone.base_env.airspace.recorded_pairs() is None


def test_vector_sensing_pass_hands_its_pairs_to_the_next_wrapper(monkeypatch: pytest.MonkeyPatch,
                                                                 gathers: list[int]) -> None:
    """The vector wrappers' hand-off from the threat in the pass to a post-hoc filter (the
    filter's own sensing form is off here; tested in test_in_sensing_filters.py)."""
    monkeypatch.setattr(in_sensing, "filter_of", lambda stage, airspace: None)

    def rollout() -> list[np.ndarray]:
        envs = gym.make_vec("UASSep-v0", num_envs=3, vectorization_mode="vector_entry_point", scenario=SHORT)
        envs = VectorStageWrapper(VectorStageWrapper(envs, make_threat("adversarial", R=0.6)),
                                  make_filter("observation", R_max=0.6))
        obs, _ = envs.reset(seed=9)
        out = [obs["observation"].copy()]
        rng = np.random.default_rng(2)
        for _ in range(40):
            obs, *_ = envs.step(rng.integers(0, 3, (3, envs.unwrapped.n_flights)))
            out.append(obs["observation"].copy())
        return out

    fused = rollout()
    assert len(gathers) == 1  # the reset's rows: a reset records nothing
    gathers.clear()
    _post_hoc(monkeypatch)
    reference = rollout()
    assert len(gathers) == 41
    for a, b in zip(fused, reference, strict=True):
        assert np.array_equal(a, b)


def test_torchrl_transform_inserted_in_front_stops_the_sensing_form(post_hoc_calls: list[int]) -> None:
    """A foreign transform inserted before the threat after some steps: from then on the
    threat runs post hoc on the foreign transform's rows."""
    env = TransformedEnv(UASSepTorchEnv(num_envs=2, seed=4), Compose(_threat_transform()))
    td = env.reset()
    hold = torch.ones(2, env.base_env.n_flights, dtype=torch.long)
    for _ in range(5):
        td[ACTION_KEY] = hold
        td = env.step(td)["next"]
    assert not post_hoc_calls
    env.insert_transform(0, ShiftIntruders())
    td = env.reset()
    for _ in range(5):
        td[ACTION_KEY] = hold
        td = env.step(td)["next"]
        truth = env.base_env.airspace.true_observation()
        shifted = truth.clone()
        shifted[..., 4::5] += 7.0 * shifted[..., 8::5]
        expected = adversarial_observation(env.base_env.layout, shifted, 0.6, kernel="torch")
        assert torch.equal(td[OBSERVATION_KEY], expected)
        assert torch.equal(env.base_env.airspace.observation, truth)
    assert len(post_hoc_calls) == 6


def test_transform_outside_an_env_never_arms_anything() -> None:
    """The inverse call a replay buffer makes on its own transform (no env, no container)."""
    transform = _threat_transform()
    td = TensorDict({OBSERVATION_KEY: torch.zeros(1, 3, 44),
                     ("agents", "active"): torch.zeros(1, 3, 1, dtype=torch.bool)}, batch_size=[1])
    assert transform.inv(td) is not None
    assert transform._armed is None
