"""Safety filters inside the simulator's sensing pass (:mod:`uas_sep_env.simulator.sensing_filter`):
the rows, slacks and barriers equal the post-hoc stages' bit for bit, and a stage without a
vouched form stays out of the pass (:mod:`uas_sep_env.stages._forms`)."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
import torch

import uas_sep_env  # noqa: F401  (registers UASSep-v0)
from tests.conftest import QUICK
from tests.stages.helpers import random_traffic
from uas_sep_env.bounds import GNSSBounds
from uas_sep_env.filters.cbf import cbf_assessment
from uas_sep_env.filters.certified import certified_assessment
from uas_sep_env.filters.degradation import adversarial_observation
from uas_sep_env.filters.pairs import read_pairs
from uas_sep_env.filters.predictive import predictive_assessment
from uas_sep_env.filters.worst_case import worst_case_observation
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.simulator import sensing_kernel
from uas_sep_env.simulator.core import BatchedAirspace
from uas_sep_env.simulator.sensing import sense
from uas_sep_env.simulator.sensing_filter import SensingFilter, SensingPlan
from uas_sep_env.simulator.sensing_threat import HeadingDirections
from uas_sep_env.stages import _forms
from uas_sep_env.stages.safety.cbf import CBFSafetyFilter
from uas_sep_env.stages.safety.certified import CertifiedSafetyFilter
from uas_sep_env.stages.safety.observation import WorstCaseObservationFilter
from uas_sep_env.stages.safety.predictive import PredictiveSafetyFilter, RightOfWayPredictiveFilter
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


def _chain_through_the_pass(dtype: torch.dtype, with_threat: bool, seed: int, first: Any, second: Any
                            ) -> tuple[tuple[torch.Tensor, torch.Tensor], list[tuple[Any, torch.Tensor]], torch.Tensor]:
    """Threat (or the truth), ``first``, an observation filter, ``second`` through the pass on
    random traffic: ``((slack, least) of the pass, [(first, the rows it saw), (second, the
    rows it saw)], active)``; the pass's rows are checked to be the post-hoc stages'."""
    position, active, own = random_traffic(dtype, seed=seed, slowest_mps=7.0)
    b = position.shape[0]
    threat_stage = AdversarialDegradation(R=torch.tensor([0.0, 0.3, 0.75, 1.0, 0.5]))
    observation_filter = WorstCaseObservationFilter(R_max=0.6, alpha_s=4.0)
    forms = tuple(s.sensing_filter(b, dtype) for s in (first, observation_filter, second))
    assert [f.kind for f in forms] == [forms[0].kind, "observation", forms[0].kind]
    threat = threat_stage.sensing_threat(b, dtype) if with_threat else None
    cos, sin = HeadingDirections().of(own[1].numpy(), whole_batch=False)
    if threat is not None:
        kernel_threat = (*threat.kernel_arguments(None, lambda salt: pytest.fail("no draws")), cos, sin, True)
    else:
        kernel_threat = sensing_kernel.truth_threat(cos, sin)
    sensed = sense(_LAYOUT, position, active, own, "fused", threat=kernel_threat,
                   filters=SensingPlan(threat, forms).kernel_filters(None))
    rows = sense(_LAYOUT, position, active, own, "fused").observation.clone()
    if with_threat:
        rows = adversarial_observation(_LAYOUT, rows, threat_stage.R)
    settings = [(first, rows)]
    rows = worst_case_observation(_LAYOUT, rows, observation_filter.R_max, alpha_s=4.0)
    settings.append((second, rows))
    assert torch.equal(sensed.observation, rows)
    return sensed.assessed, settings, active


_LAYOUT = ObservationLayout(sensing_range_m=2500.0)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("with_threat", [True, False])
def test_sensing_pass_predictive_filters_as_the_post_hoc_stage(dtype: torch.dtype, with_threat: bool) -> None:
    """Threat (or the truth), predictive filter, observation filter, predictive filter again
    (other horizon, separation and backup): each predictive slack the pass leaves equals the
    post-hoc assessment of the rows it saw, bit for bit (the plan kernel on the same pairs);
    the torch reference within its float32 rounding."""
    first = PredictiveSafetyFilter(R_max=torch.tensor([0.2, 0.5, 0.9, 1.0, 0.0]),
                                   alpha_s=torch.tensor([5.0, 2.0, 8.0, 1.0, 3.0]))
    second = PredictiveSafetyFilter(R_max=0.3, horizon_s=12, separation_m=150.0, backup="hold_action")
    (slack, least), settings, active = _chain_through_the_pass(dtype, with_threat, 12, first, second)
    assert first.sensing_filter(5, dtype).kind == second.sensing_filter(5, dtype).kind == "predictive"
    layout = _LAYOUT
    for position_in_plan, (stage, seen) in zip((0, 2), settings, strict=True):
        options = dict(horizon_s=stage.horizon_s, d_safe_m=stage.separation_m, bounds=stage.bounds,
                       alpha_s=stage.alpha_s, backup=stage.backup)
        expected = predictive_assessment(layout, seen, stage.R_max, kernel="fused", **options)
        got = np.asarray(slack[position_in_plan])
        assert np.array_equal(got, expected.reshape(-1, 3).numpy())
        assert np.isinf(np.asarray(least[position_in_plan])).all()
        reference = predictive_assessment(layout, seen, stage.R_max, kernel="torch", **options).reshape(-1, 3)
        finite = np.isfinite(got)
        assert finite.sum() > 30 and np.array_equal(finite, np.isfinite(reference.numpy()))
        assert np.allclose(got[finite], reference.numpy()[finite], atol=0.05, rtol=0)
    assert np.isinf(np.asarray(slack[0])[~active.reshape(-1).numpy()]).all()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("with_threat", [True, False])
def test_sensing_pass_certified_filters_as_the_post_hoc_stage(dtype: torch.dtype, with_threat: bool) -> None:
    """Threat (or the truth), certified filter (a bound per batch row), observation filter,
    certified filter again (one action of intruder change, another horizon and separation):
    each certified slack the pass leaves equals the post-hoc assessment of the rows it saw,
    bit for bit (the same pairs, error radii and plan kernel)."""
    first = CertifiedSafetyFilter(R_max=torch.tensor([0.2, 0.5, 1.0 / 3.0, 1.0, 0.0]))
    second = CertifiedSafetyFilter(R_max=0.3, horizon_s=12, separation_m=150.0, intruder_model="one_change",
                                   fallback="least_violating")
    (slack, least), settings, active = _chain_through_the_pass(dtype, with_threat, 14, first, second)
    assert first.sensing_filter(5, dtype).kind == second.sensing_filter(5, dtype).kind == "certified"
    layout = _LAYOUT
    for position_in_plan, (stage, seen) in zip((0, 2), settings, strict=True):
        pairs = read_pairs(layout, seen)
        result = certified_assessment(pairs, stage.R_max, horizon_s=stage.horizon_s, bounds=stage.bounds,
                                      d_safe_m=stage.separation_m, intruder_model=stage.intruder_model)
        expected = pairs.dense_rows(result.slack.to(dtype)).reshape(-1, 3)
        got = np.asarray(slack[position_in_plan])
        assert np.array_equal(got.view(np.uint8), expected.numpy().view(np.uint8))
        assert np.isinf(np.asarray(least[position_in_plan])).all()
        assert (got < 0).any() and (np.isfinite(got) & (got >= 0)).any()  # both outcomes occur
    assert np.isinf(np.asarray(slack[0])[~active.reshape(-1).numpy()]).all()


def test_plans_in_portions_equal_the_post_hoc_stages() -> None:
    """A pass with more kept pairs than it collects before it plans (``_PLAN_BATCH``) runs the
    plan kernels on several portions of whole batch rows: the predictive and certified slacks
    are still the post-hoc stages' on the rows, bit for bit."""
    g = torch.Generator().manual_seed(3)
    b, n = 12, 60
    position = torch.rand(b, n, 2, generator=g, dtype=torch.float64).mul(2500.0).to(torch.float32)
    active = torch.rand(b, n, generator=g) < 0.9
    own = (torch.rand(b, n, generator=g) * 28.0 + 7.5, (torch.rand(b, n, generator=g) * 2.0 - 1.0) * torch.pi,
           torch.rand(b, n, generator=g) * 9000.0, torch.zeros(b, n))
    layout = ObservationLayout(sensing_range_m=750.0)
    predictive, certified = PredictiveSafetyFilter(R_max=0.5), CertifiedSafetyFilter(R_max=0.7)
    forms = tuple(stage.sensing_filter(b, torch.float32) for stage in (predictive, certified))
    cos, sin = HeadingDirections().of(own[1].numpy(), whole_batch=False)
    sensed = sense(layout, position, active, own, "fused", threat=sensing_kernel.truth_threat(cos, sin),
                   filters=SensingPlan(None, forms).kernel_filters(None))
    rows = sense(layout, position, active, own, "fused").observation
    assert sensed.kept_row.shape[0] > 3 * sensing_kernel._PLAN_BATCH
    slack = sensed.assessed[0]
    expected = predictive_assessment(layout, rows, 0.5, horizon_s=predictive.horizon_s,
                                     d_safe_m=predictive.separation_m, bounds=predictive.bounds, kernel="fused")
    assert np.array_equal(np.asarray(slack[0]), expected.reshape(-1, 3).numpy())
    pairs = read_pairs(layout, rows)
    result = certified_assessment(pairs, 0.7, horizon_s=certified.horizon_s, bounds=certified.bounds)
    assert np.array_equal(np.asarray(slack[1]), pairs.dense_rows(result.slack.to(torch.float32)).reshape(-1, 3).numpy())


def test_a_certified_form_only_where_the_pass_covers_it() -> None:
    """One bound per batch row and no predictive recovery: the form; otherwise the stage runs
    after the step. The form follows a reassigned setting (the cache key holds them)."""
    assert CertifiedSafetyFilter(0.5).sensing_filter(4, torch.float32).kind == "certified"
    assert CertifiedSafetyFilter(0.5, fallback="predictive").sensing_filter(4, torch.float32) is None
    assert CertifiedSafetyFilter(0.5, aircraft_bounds="accuracy").sensing_filter(4, torch.float32) is None
    stage = CertifiedSafetyFilter(0.5)
    form = stage.sensing_filter(4, torch.float32)
    assert form is stage.sensing_filter(4, torch.float32)
    stage.horizon_s = 9
    assert stage.sensing_filter(4, torch.float32).plans.horizon_s == 9
    with pytest.raises(ValueError, match="certificate"):
        SensingFilter("certified", form.rates, stage)
    with pytest.raises(ValueError, match="kappa_pos_m"):
        dataclasses.replace(form.plans, kappa_pos_m=-1.0)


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



def test_a_predictive_form_follows_its_plan_settings() -> None:
    """The cached sensing form is rebuilt when a plan setting is reassigned (as the post-hoc
    stage reads it afresh), so the pass never plans with the old horizon."""
    stage = PredictiveSafetyFilter(R_max=0.5)
    form = stage.sensing_filter(4, torch.float32)
    assert form is stage.sensing_filter(4, torch.float32)  # cached while nothing changed
    stage.horizon_s = form.plans.horizon_s + 5
    assert stage.sensing_filter(4, torch.float32).plans.horizon_s == form.plans.horizon_s + 5
    stage.separation_m = 150.0
    assert stage.sensing_filter(4, torch.float32).plans.separation_m == 150.0

def test_filters_without_a_sensing_form() -> None:
    """Only the fused kernel's case joins the sensing pass: the paper solver, exact headings,
    one bound per row, no gradients; a subclass that changes the assessment does not inherit it."""
    airspace = BatchedAirspace(QUICK, num_envs=2)
    assert _forms.filter_of(CBFSafetyFilter(R_max=0.5), airspace) is not None
    assert _forms.filter_of(WorstCaseObservationFilter(R_max=0.5), airspace) is not None
    for stage in (CBFSafetyFilter(R_max=0.5, solver="exact"), WorstCaseObservationFilter(R_max=0.5, solver="exact"),
                  CBFSafetyFilter(R_max=0.5, aircraft_bounds="accuracy"),
                  CBFSafetyFilter(R_max=0.5, bounds=GNSSBounds(kappa_heading_rad=0.1)),
                  CBFSafetyFilter(R_max=torch.tensor(0.5, requires_grad=True)),
                  PredictiveSafetyFilter(R_max=0.5, kernel="torch"), RightOfWayPredictiveFilter(R_max=0.5),
                  PredictiveSafetyFilter(R_max=0.5, aircraft_bounds="accuracy")):
        assert _forms.filter_of(stage, airspace) is None, stage
    assert _forms.filter_of(PredictiveSafetyFilter(R_max=0.5), airspace).kind == "predictive"

    class Tweaked(CBFSafetyFilter):
        def assess(self, ctx):  # type: ignore[no-untyped-def]
            return super().assess(ctx)

    assert _forms.filter_of(Tweaked(R_max=0.5), airspace) is None
    assert _forms.filter_of(CBFSafetyFilter(R_max=0.5), BatchedAirspace(QUICK, num_envs=2, kernel="torch")) is None


