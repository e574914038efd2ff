"""Safety filters run inside the simulator's sensing pass (:mod:`uas_sep_env.sensing_filter`,
:mod:`uas_sep_env.stages._in_sensing`): the rows, slacks and barriers equal the post-hoc
stages' bit for bit, the sensing pass really does the work, the chain stops where a stage
cannot join it, and rows sensed without the plan send the whole chain back post hoc."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from torchrl.envs import Compose, Transform, TransformedEnv

import uas_sep_env  # noqa: F401  (registers UASSep-v0)
from tests.conftest import QUICK
from tests.stages.helpers import ShiftIntruders, all_post_hoc, random_traffic
from uas_sep_env import UASSepTorchEnv, sensing_kernel
from uas_sep_env.bounds import GNSSBounds
from uas_sep_env.core import BatchedAirspace
from uas_sep_env.filters.cbf import cbf_assessment
from uas_sep_env.filters.degradation import adversarial_observation
from uas_sep_env.filters.worst_case import worst_case_observation
from uas_sep_env.keys import ACTION_KEY, OBSERVATION_KEY
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.sensing import sense
from uas_sep_env.sensing_filter import SensingFilter, SensingPlan
from uas_sep_env.sensing_threat import HeadingDirections
from uas_sep_env.stages import StageTransform, make_filter, make_threat
from uas_sep_env.stages import _in_sensing as in_sensing
from uas_sep_env.stages.safety.cbf import CBFSafetyFilter
from uas_sep_env.stages.safety.observation import WorstCaseObservationFilter
from uas_sep_env.stages.threats.adversarial import AdversarialDegradation

pytestmark = pytest.mark.skipif(not sensing_kernel.AVAILABLE, reason="the sensing pass is the fused kernel")

SHORT = dataclasses.replace(QUICK, time_limit_s=60)
"""Crossing traffic within seconds, episodes of 60 s: rows reset in mid-run."""

# ----------------------------------------------------------------------------- the kernel
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("with_threat", [True, False])
def test_sensing_pass_filters_as_the_post_hoc_stages(dtype: torch.dtype, with_threat: bool) -> None:
    """Threat (or the truth), CBF, observation filter, CBF again: the rows and both
    assessments equal the post-hoc functions' by the fused kernels and the torch reference
    (per-row bounds, barrier weights and decay rates)."""
    position, active, own = random_traffic(dtype, seed=11, slowest_mps=7.0)
    b = position.shape[0]
    layout = ObservationLayout(sensing_range_m=2500.0)
    threat_stage = AdversarialDegradation(R=torch.tensor([0.0, 0.3, 0.75, 1.0, 0.5]))
    cbf = CBFSafetyFilter(R_max=torch.tensor([0.2, 0.5, 0.9, 1.0, 0.0]),
                          alpha_s=torch.tensor([5.0, 2.0, 8.0, 1.0, 3.0]),
                          gamma=torch.tensor([0.2, 0.5, 0.9, 0.1, 0.3]))
    observation_filter = WorstCaseObservationFilter(R_max=0.6, alpha_s=4.0)
    second = CBFSafetyFilter(R_max=0.3)
    forms = tuple(s.sensing_filter(b, dtype) for s in (cbf, observation_filter, second))
    threat = threat_stage.sensing_threat(b, dtype) if with_threat else None
    plan = SensingPlan(threat, forms)
    cos, sin = HeadingDirections().of(own[1].numpy(), whole_batch=False)
    if threat is not None:
        kernel_threat = (*threat.kernel_arguments(None, lambda salt: pytest.fail("no draws")), cos, sin, True)
    else:
        kernel_threat = sensing_kernel.truth_threat(cos, sin)
    sensed = sense(layout, position, active, own, "fused", threat=kernel_threat, filters=plan.kernel_filters(None))
    truth = sense(layout, position, active, own, "fused")
    assert int(truth.observation[..., 8::5].sum()) > 40  # many filled slots
    slack, least = sensed.assessed
    for kernel in ("fused", "torch"):
        rows = truth.observation.clone()
        if with_threat:
            rows = adversarial_observation(layout, rows, threat_stage.R, kernel=kernel)
        expected_slack, expected_least, _ = cbf_assessment(layout, rows, cbf.R_max, alpha_s=cbf.alpha_s,
                                                           gamma=cbf.gamma, kernel=kernel)
        rows = worst_case_observation(layout, rows, observation_filter.R_max, alpha_s=4.0, kernel=kernel)
        second_slack, second_least, _ = cbf_assessment(layout, rows, 0.3, kernel=kernel)
        assert torch.equal(sensed.observation, rows)
        assert torch.equal(torch.signbit(sensed.observation), torch.signbit(rows))
        assert np.array_equal(slack[0], expected_slack.reshape(-1, 3).numpy())
        assert np.array_equal(least[0], expected_least.reshape(-1).numpy())
        assert np.array_equal(slack[2], second_slack.reshape(-1, 3).numpy())
        assert np.array_equal(least[2], second_least.reshape(-1).numpy())
    assert np.isinf(np.asarray(slack[0])[~active.reshape(-1).numpy()]).all()  # NumPy on the array, not the tensor
    assert torch.equal(sensed.intruder_ids, truth.intruder_ids)


def test_filter_forms_validate_and_match() -> None:
    stage = CBFSafetyFilter(R_max=0.5)
    form = stage.sensing_filter(4, torch.float32)
    assert form is stage.sensing_filter(4, torch.float32)  # cached
    assert form.matches(SensingFilter("action", form.rates.copy(), stage))
    assert not form.matches(SensingFilter("observation", form.rates.copy(), stage))
    assert not form.matches(SensingFilter("action", form.rates.copy(), CBFSafetyFilter(R_max=0.5)))
    with pytest.raises(ValueError, match="kind"):
        SensingFilter("cbf", form.rates, stage)
    with pytest.raises(ValueError, match="rates"):
        SensingFilter("action", form.rates[:3], stage)
    with pytest.raises(TypeError, match="float32 or float64"):
        SensingFilter("action", form.rates.astype(np.float16), stage)
    with pytest.raises(ValueError, match="a threat or a filter"):
        SensingPlan(None)
    with pytest.raises(ValueError, match="same rows"):
        SensingPlan(None, (form, CBFSafetyFilter(R_max=0.5).sensing_filter(3, torch.float32)))
    plan = SensingPlan(None, (form,))
    assert plan.matches(SensingPlan(None, (SensingFilter("action", form.rates.copy(), stage),)))
    assert not plan.matches(SensingPlan(AdversarialDegradation(R=0.5).sensing_threat(4, torch.float32), (form,)))


def test_filters_without_a_sensing_form() -> None:
    """Only the fused kernel's case joins the sensing pass: the paper solver, exact headings,
    one bound per row, no gradients; a subclass that changes the assessment does not inherit it."""
    airspace = BatchedAirspace(QUICK, num_envs=2)
    assert in_sensing.filter_of(CBFSafetyFilter(R_max=0.5), airspace) is not None
    assert in_sensing.filter_of(WorstCaseObservationFilter(R_max=0.5), airspace) is not None
    for stage in (CBFSafetyFilter(R_max=0.5, solver="exact"), WorstCaseObservationFilter(R_max=0.5, solver="exact"),
                  CBFSafetyFilter(R_max=0.5, aircraft_bounds="accuracy"),
                  CBFSafetyFilter(R_max=0.5, bounds=GNSSBounds(kappa_heading_rad=0.1)),
                  CBFSafetyFilter(R_max=torch.tensor(0.5, requires_grad=True))):
        assert in_sensing.filter_of(stage, airspace) is None, stage

    class Tweaked(CBFSafetyFilter):
        def assess(self, ctx):  # type: ignore[no-untyped-def]
            return super().assess(ctx)

    assert in_sensing.filter_of(Tweaked(R_max=0.5), airspace) is None
    assert in_sensing.filter_of(CBFSafetyFilter(R_max=0.5), BatchedAirspace(QUICK, num_envs=2, kernel="torch")) is None


def test_simulator_sensing_plan_bookkeeping() -> None:
    airspace = BatchedAirspace(QUICK, num_envs=3)
    airspace.reset()
    form = CBFSafetyFilter(R_max=0.5).sensing_filter(3, torch.float32)
    assert airspace.sense_under(None, filters=(form,))
    plan = airspace.sensing_plan
    hold = torch.ones(3, airspace.n_flights, dtype=torch.long)
    airspace.step(hold)
    assert airspace.rows_sensed_under(plan).all() and not airspace.rows_sensed_under(None).any()
    slack, least = airspace.assessment(plan, 0)
    assert slack.shape == (3, airspace.n_flights, 3) and least.shape == (3, airspace.n_flights)
    held = slack.clone()
    airspace.reset(torch.tensor([False, True, False]))  # a partial pass keeps the other rows' values
    again, _ = airspace.assessment(plan, 0)
    assert torch.equal(again[0], held[0]) and torch.equal(again[2], held[2])
    assert torch.equal(slack, held)  # what was handed out earlier is never written
    airspace.sense_under(None)
    airspace.reset(torch.tensor([True, False, False]))
    assert airspace.rows_sensed_under(plan).tolist() == [False, True, True]
    assert torch.equal(airspace.true_observation()[0], airspace.observation[0])
    with pytest.raises(ValueError, match="covers 3 rows"):
        BatchedAirspace(QUICK, num_envs=2).sense_under(None, filters=(form,))
    assert not BatchedAirspace(QUICK, num_envs=3, kernel="torch").sense_under(None, filters=(form,))


# ----------------------------------------------------------------------------- TorchRL
def _stage(kind: str) -> StageTransform:
    per_row = torch.tensor([0.3, 0.9, 0.5])
    stages = {
        "adversarial": lambda: make_threat("adversarial", R=per_row),
        "contamination": lambda: make_threat("contamination", R=0.6),
        "uniform": lambda: make_threat("uniform", R=0.8),
        "observation": lambda: make_filter("observation", R_max=0.5),
        "cbf": lambda: make_filter("action", R_max=torch.tensor([0.2, 0.6, 1.0]), gamma=0.3),
        "exact": lambda: make_filter("observation", R_max=0.4, solver="exact"),
    }
    return StageTransform(stages[kind]())


def _rollout(kinds: tuple[str, ...], steps: int = 80, foreign: Transform | None = None) -> tuple[list, TransformedEnv]:
    """Random steps with a short time limit (collector-style partial resets)."""
    transforms = [_stage(k) for k in kinds]
    if foreign is not None:
        transforms.insert(1, foreign)
    env = TransformedEnv(UASSepTorchEnv(num_envs=3, scenario=SHORT, seed=5), Compose(*transforms))
    g = torch.Generator().manual_seed(2)
    td = env.reset()
    out = [td.clone()]
    shape = env.full_action_spec[ACTION_KEY].shape
    for _ in range(steps):
        td[ACTION_KEY] = torch.randint(0, 3, shape, generator=g)
        data, td = env.step_and_maybe_reset(td)
        out.append(data.clone())
    return out, env


def _assert_same_rollouts(a: list, b: list) -> None:
    for x, y in zip(a, b, strict=True):
        assert set(x.keys(True, True)) == set(y.keys(True, True))
        for key in x.keys(True, True):
            u, v = x[key], y[key]
            same = torch.equal(u, v) or (u.is_floating_point() and u.shape == v.shape
                                         and bool(((u == v) | (u.isnan() & v.isnan())).all()))
            assert same, key


@pytest.mark.parametrize("kinds", [
    ("adversarial", "observation"), ("adversarial", "cbf"), ("adversarial", "cbf", "observation"),
    ("contamination", "cbf", "observation"), ("uniform", "observation", "cbf"),
    ("observation",), ("cbf",), ("cbf", "observation"),
])
def test_torchrl_chain_in_sensing_equals_post_hoc(monkeypatch: pytest.MonkeyPatch, filter_calls: list[str],
                                                  kinds: tuple[str, ...]) -> None:
    """Through partial resets: every entry of every step (rows, slacks, barriers, decisions,
    reports) equals the all-post-hoc run's, and no post-hoc filter kernel runs."""
    fused, env = _rollout(kinds)
    assert not filter_calls and env.base_env.airspace.sensing_plan is None
    assert any(bool(data["next", "done"].any()) for data in fused[1:])  # rows did reset
    with monkeypatch.context() as m:
        all_post_hoc(m)
        reference, _ = _rollout(kinds)
    assert filter_calls  # the reference did run them
    _assert_same_rollouts(fused, reference)


def test_torchrl_chain_stops_at_a_stage_without_a_form(monkeypatch: pytest.MonkeyPatch,
                                                       filter_calls: list[str], gathers: list[int]) -> None:
    """The exact solver after degradation + CBF runs post hoc on the rows the pass wrote, with
    the pass's recorded pairs (no gather); the result equals the all-post-hoc run's."""
    fused, _ = _rollout(("adversarial", "cbf", "exact"), steps=40)
    assert not filter_calls and not gathers
    with monkeypatch.context() as m:
        all_post_hoc(m)
        reference, _ = _rollout(("adversarial", "cbf", "exact"), steps=40)
    _assert_same_rollouts(fused, reference)


def test_torchrl_foreign_transform_breaks_the_chain(monkeypatch: pytest.MonkeyPatch,
                                                    filter_calls: list[str]) -> None:
    """Behind a foreign transform the filters must see its rows: they run post hoc."""
    fused, _ = _rollout(("adversarial", "cbf", "observation"), steps=20, foreign=ShiftIntruders())
    assert filter_calls.count("cbf_slack_pairs") == 21
    with monkeypatch.context() as m:
        all_post_hoc(m)
        reference, _ = _rollout(("adversarial", "cbf", "observation"), steps=20, foreign=ShiftIntruders())
    _assert_same_rollouts(fused, reference)


def _stack_in_traffic() -> tuple[TransformedEnv, object, torch.Tensor]:
    """Degradation, CBF and observation filter flown 20 s into traffic (every row under the
    plan): ``(env, last root tensordict, hold codes)``."""
    env = TransformedEnv(UASSepTorchEnv(num_envs=3, scenario=SHORT, seed=4),
                         Compose(_stage("adversarial"), _stage("cbf"), _stage("observation")))
    td = env.reset()
    hold = torch.ones(3, env.base_env.n_flights, dtype=torch.long)
    for _ in range(20):
        td[ACTION_KEY] = hold
        td = env.step(td)["next"]
    return env, td, hold


def _mixed_rows_run() -> list:
    """Rows stepped through the adapters (under the plan, in traffic), one row then reset on
    the simulator alone (the truth), then a partial reset of another row through the
    adapters: the rows are mixed when the adapters write the reset's output."""
    env, td, hold = _stack_in_traffic()
    env.base_env.airspace.reset(torch.tensor([False, True, False]))
    td = td.clone()
    td["_reset"] = torch.tensor([[False], [False], [True]])
    out = [env.reset(td).clone()]
    assert int(out[0][OBSERVATION_KEY][0, :, 8::5].sum()) > 0  # the planned row 0 has traffic
    td = out[-1]
    for _ in range(5):
        td[ACTION_KEY] = hold
        data, td = env.step_and_maybe_reset(td)
        out.append(data.clone())
    return out


def test_torchrl_rows_without_the_plan_run_post_hoc(monkeypatch: pytest.MonkeyPatch) -> None:
    """Mixed rows: the chain's first adapter hands the truth's rows back and every stage
    runs post hoc, as if nothing ran in the sensing pass."""
    fused = _mixed_rows_run()
    with monkeypatch.context() as m:
        all_post_hoc(m)
        reference = _mixed_rows_run()
    _assert_same_rollouts(fused, reference)


def test_truth_back_gives_the_truth_and_disarms_the_chain() -> None:
    """What the chain's first adapter does with mixed rows: the truth's rows for every row
    (whatever the pass wrote), every member disarmed; nothing when the rows are the truth."""
    env, _, _ = _stack_in_traffic()
    airspace = env.base_env.airspace
    first, *filters = list(env.transform)
    plan = SensingPlan(first.stage.sensing_threat(3, torch.float32),
                       tuple(t.stage.sensing_filter(3, torch.float32) for t in filters))
    assert airspace.rows_sensed_under(plan).all()
    truth = sense(airspace.layout, *airspace._sensing_inputs(), "fused").observation
    assert not torch.equal(airspace.observation, truth)
    members = tuple(env.transform)
    for member in members:
        member._armed = in_sensing.Armed(plan, None, False)
    armed = in_sensing.Armed(plan, None, False, members)
    assert torch.equal(in_sensing.truth_back(armed, airspace), truth)
    assert all(member._armed is None for member in members)
    airspace.sense_under(None)
    airspace.reset()
    assert in_sensing.truth_back(armed, airspace) is None
