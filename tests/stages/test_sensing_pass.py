"""A threat model inside the simulator's sensing pass (:mod:`uas_sep_env.simulator.sensing_threat`):
the kernel writes the rows the post-hoc stage would, bit for bit (the adapters' equality is
``tests/stages/test_handover.py``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

import uas_sep_env  # noqa: F401  (registers UASSep-v0)
from tests.conftest import QUICK
from tests.stages.helpers import random_traffic
from uas_sep_env.filters.degradation import adversarial_observation, contaminated_observation, uniform_observation
from uas_sep_env.filters.fused import adversarial_row_rates, per_row
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.rng import combine
from uas_sep_env.simulator import sensing_kernel
from uas_sep_env.simulator.sensing import sense
from uas_sep_env.simulator.sensing_threat import HeadingDirections, SensingThreat
from uas_sep_env.stages.threats.adversarial import AdversarialDegradation
from uas_sep_env.stages.threats.contamination import ContaminationDegradation
from uas_sep_env.stages.threats.uniform import UniformDegradation

pytestmark = pytest.mark.skipif(not sensing_kernel.AVAILABLE, reason="the sensing pass is the fused kernel")

SHORT = dataclasses.replace(QUICK, time_limit_s=60)
"""Crossing traffic within seconds, episodes of 60 s: rows reset in mid-run."""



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


