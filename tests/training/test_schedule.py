"""The degradation schedule over R, its config validation, and the in-place R contract:
the training env's GNSSDegradationTransform reads the (num_envs,) tensor the trainer fills."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs import TransformedEnv

from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv
from uas_sep_env.apps.training import DegradationSchedule, TrainConfig
from uas_sep_env.apps.training.ppo import _make_env
from uas_sep_env.filters import adversarial_observation
from uas_sep_env.keys import ACTION_KEY, ACTIVE_KEY, OBSERVATION_KEY


def test_constant_and_linear_schedules() -> None:
    constant = DegradationSchedule("constant", r_end=0.7, iterations=10)
    assert [constant.value(i) for i in (1, 5, 10, 50)] == [0.7] * 4
    ramp = DegradationSchedule("linear", r_end=0.8, r_start=0.0, ramp_fraction=0.5, iterations=10)
    # Ramp over iterations 1..5 (4 steps of 0.2), then constant.
    assert [round(ramp.value(i), 6) for i in (1, 2, 5, 6, 10)] == [0.0, 0.2, 0.8, 0.8, 0.8]
    assert ramp.maximum() == 0.8
    down = DegradationSchedule("linear", r_end=0.2, r_start=0.6, ramp_fraction=1.0, iterations=5)
    assert down.maximum() == 0.6 and down.value(1) == 0.6 and down.value(5) == pytest.approx(0.2)
    t = ramp.tensor(4, iteration=2)
    assert t.shape == (4,) and t.dtype == torch.float32 and torch.allclose(t, torch.full((4,), 0.2))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"kind": "cosine"}, "degradation_schedule"),
        ({"r_end": 1.5}, "degradation_r"),
        ({"r_start": -0.1}, "degradation_r_start"),
        ({"ramp_fraction": 0.0}, r"degradation_ramp_fraction must be in \(0, 1\], got 0.0"),
        ({"ramp_fraction": 1.5}, "degradation_ramp_fraction"),
        ({"iterations": 0}, "iterations"),
    ],
)
def test_schedule_validation_names_parameter_and_value(kwargs: dict, match: str) -> None:  # type: ignore[type-arg]
    with pytest.raises(ValueError, match=match):
        DegradationSchedule(**kwargs)


def test_config_degradation_fields() -> None:
    config = TrainConfig(degradation_r=0.6)
    assert config.degradation_model == "contamination"  # R-contamination is the default model
    assert config.schedule() == DegradationSchedule("constant", 0.6, 0.0, 0.5, config.iterations)
    assert TrainConfig().schedule() is None
    linear = TrainConfig(degradation_r=0.9, degradation_schedule="linear", degradation_r_start=0.1,
                         degradation_ramp_fraction=0.25, iterations=100)
    assert linear.schedule().value(25) == pytest.approx(0.9)  # type: ignore[union-attr]
    assert linear.schedule().value(24) < 0.9  # type: ignore[union-attr]
    with pytest.raises(ValueError, match="needs degradation_r"):
        TrainConfig(degradation_schedule="linear")
    with pytest.raises(ValueError, match="degradation_r_start must be in"):
        TrainConfig(degradation_r=0.5, degradation_schedule="linear", degradation_r_start=2.0)
    with pytest.raises(ValueError, match="degradation_ramp_fraction"):
        TrainConfig(degradation_r=0.5, degradation_ramp_fraction=0.0)
    with pytest.raises(ValueError, match="degradation_model"):
        TrainConfig(degradation_r=0.5, degradation_model="gaussian")


def _hold(td):  # type: ignore[no-untyped-def]
    active = td.get(ACTIVE_KEY).squeeze(-1)
    td.set(ACTION_KEY, torch.ones(active.shape, dtype=torch.long))
    return td


def _step_with_pairs(env: TransformedEnv, steps: int = 150):  # type: ignore[no-untyped-def]
    """The state after ``steps`` hold steps of the default scenario (intruders in view by then)."""
    td = env.reset()
    for _ in range(steps):
        td = env.step(_hold(td)).get("next").clone()
    layout = env.base_env.layout if isinstance(env, TransformedEnv) else env.layout
    assert td.get(OBSERVATION_KEY)[..., layout.intruder_column(0, "valid")].sum() > 0
    return td


def test_the_transform_reads_the_tensor_the_trainer_fills_in_place() -> None:
    config = TrainConfig(num_envs=2, degradation_r=1.0, degradation_model="deterministic",
                         degradation_schedule="linear", degradation_r_start=0.0, iterations=10)
    env, R = _make_env(config, None)
    assert R is not None and R.shape == (2,) and R.dtype == torch.float32
    assert torch.equal(R, torch.zeros(2))  # the schedule's first value
    transform = env.transform[0]
    base_td = _step_with_pairs(env.base_env)  # true rows with intruders in view
    true = base_td.get(OBSERVATION_KEY).clone()
    active = base_td.get(ACTIVE_KEY).squeeze(-1)
    layout = env.base_env.layout

    assert torch.equal(transform.forward(base_td.clone()).get(OBSERVATION_KEY), true)
    R.fill_(1.0)  # what the trainer does between iterations
    degraded = transform.forward(base_td.clone()).get(OBSERVATION_KEY)
    expected = adversarial_observation(layout, true, 1.0, active=active)
    assert not torch.equal(degraded, true)
    torch.testing.assert_close(degraded, expected)
    R.fill_(0.5)
    torch.testing.assert_close(
        transform.forward(base_td.clone()).get(OBSERVATION_KEY),
        adversarial_observation(layout, true, 0.5, active=active),
    )


def test_filled_r_reaches_the_stepped_env_and_spec_holds_for_the_maximum() -> None:
    """Stepping the training env: R = 0 reproduces the undegraded env exactly; after
    R.fill_(1) the same traffic is observed degraded. The spec keeps the bounds of the
    schedule's maximum R even while R is 0."""
    config = TrainConfig(num_envs=2, degradation_r=1.0, degradation_model="deterministic",
                         degradation_schedule="linear", iterations=10)
    env, R = _make_env(config, None)
    plain = UASSepTorchEnv(num_envs=2, seed=config.seed)
    zero = _step_with_pairs(env).get(OBSERVATION_KEY)
    assert torch.equal(zero, _step_with_pairs(plain).get(OBSERVATION_KEY))
    R.fill_(1.0)
    assert not torch.equal(_step_with_pairs(env).get(OBSERVATION_KEY), zero)
    R.fill_(0.0)
    high = env.observation_spec[OBSERVATION_KEY].space.high
    base_high = plain.observation_spec[OBSERVATION_KEY].space.high
    assert bool((high > base_high).any())  # widened for R = 1 although R is 0 now


def test_probabilistic_training_env_is_seeded_by_the_config() -> None:
    """The contamination draws come from the transform's generator, seeded with the run's
    seed (it used OS entropy before, so two runs with one seed differed)."""
    config = TrainConfig(num_envs=2, degradation_r=0.5)
    a = _step_with_pairs(_make_env(config, None)[0]).get(OBSERVATION_KEY)
    b = _step_with_pairs(_make_env(config, None)[0]).get(OBSERVATION_KEY)
    assert torch.equal(a, b)


def test_row_fraction_mixes_degraded_and_nominal_rows_in_place() -> None:
    schedule = DegradationSchedule("constant", r_end=0.9, iterations=10, row_fraction=0.25)
    R = torch.full((8,), 7.0)
    assert schedule.fill(R, 3) is R
    assert torch.allclose(R, torch.tensor([0.9, 0.9, 0, 0, 0, 0, 0, 0]))
    assert schedule.degraded_rows(2) == 1 and schedule.degraded_rows(1) == 1
    with pytest.raises(ValueError, match=r"degradation_row_fraction must be in \(0, 1\], got 0.0"):
        DegradationSchedule(row_fraction=0.0)
    with pytest.raises(ValueError, match="degradation_row_fraction.*needs degradation_r"):
        TrainConfig(degradation_row_fraction=0.5)
    assert TrainConfig(degradation_r=1.0, degradation_row_fraction=0.5).schedule().row_fraction == 0.5  # type: ignore[union-attr]


def test_row_fraction_leaves_the_nominal_rows_undegraded() -> None:
    config = TrainConfig(num_envs=2, degradation_r=1.0, degradation_model="deterministic",
                         degradation_row_fraction=0.5)
    env, R = _make_env(config, None)
    assert torch.equal(R, torch.tensor([1.0, 0.0]))  # type: ignore[arg-type]
    degraded = _step_with_pairs(env).get(OBSERVATION_KEY)
    true = _step_with_pairs(UASSepTorchEnv(num_envs=2, seed=config.seed)).get(OBSERVATION_KEY)
    assert torch.equal(degraded[1], true[1]) and not torch.equal(degraded[0], true[0])
