"""The shared battery over every wrapper stack: Gymnasium's env checker, truthful spaces,
zero rows, recorded specs, and identical traffic for observation-only stacks."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from wrapper_cases import OBSERVATION_ONLY, STACKS, actions, base_env


@pytest.fixture(params=sorted(STACKS))
def stack(request: pytest.FixtureRequest):
    env = STACKS[request.param](base_env())
    env.stack_name = request.param
    yield env
    env.close()


def test_check_env(stack) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "is different from the unwrapped version"
        check_env(stack, skip_render_check=True)


def test_battery(stack) -> None:
    obs, info = stack.reset(seed=3)
    layout = stack.unwrapped.layout
    valid_cols = [layout.intruder_column(k, "valid") for k in range(layout.num_intruders)]
    seen_pairs = 0
    for t, action in enumerate(actions(stack.unwrapped.n_flights, 60)):
        assert stack.observation_space.contains(obs), f"observation outside its space at t={t}"
        rows = obs["observation"]
        assert (rows[obs["active"] == 0] == 0).all(), "inactive rows must stay zero"
        seen_pairs += int(rows[:, valid_cols].sum())
        obs, reward, terminated, truncated, info = stack.step(action)
        assert np.isfinite(reward)
        if terminated or truncated:
            obs, info = stack.reset()
    assert seen_pairs > 50, "the scenario should produce encounters"
    recorded = [w.name for w in stack.spec.additional_wrappers]
    for name in ("GNSSDegradation", "ObservationFilter", "CBFActionFilter"):
        assert (name in recorded) == (name in type_names(stack))


def type_names(env) -> list[str]:
    names = []
    while hasattr(env, "env"):
        names.append(type(env).__name__)
        env = env.env
    return names


@pytest.mark.parametrize("name", OBSERVATION_ONLY)
def test_observation_wrappers_leave_traffic_unchanged(name: str) -> None:
    bare, wrapped = base_env(), STACKS[name](base_env())
    bare.reset(seed=11)
    wrapped.reset(seed=11)
    for action in actions(bare.unwrapped.n_flights, 80, seed=1):
        _, r0, *_, i0 = bare.step(action)
        _, r1, *_, i1 = wrapped.step(action)
        assert np.array_equal(i0["positions_m"], i1["positions_m"]) and r0 == r1
    # The degradation draws never touched the base env's generator.
    assert (bare.unwrapped.np_random.bit_generator.state
            == wrapped.unwrapped.np_random.bit_generator.state)


def test_spaces_are_widened_truthfully() -> None:
    from uas_sep_env.wrappers import GNSSDegradation, ObservationFilter

    env = base_env()
    layout = env.unwrapped.layout
    col = layout.intruder_column(0, "rel_east")
    speed = layout.own_index("speed")
    box0 = env.observation_space["observation"]
    degraded = GNSSDegradation(env, R=0.5)
    box1 = degraded.observation_space["observation"]
    both = ObservationFilter(degraded, R_max=0.25)
    box2 = both.observation_space["observation"]
    # The env below returns the stack's output once the wrappers handed it their stages.
    assert env.observation_space["observation"] == box2
    # R = 0.5: relative positions +- 2 R kappa_p = 60 m, speeds +- R kappa_v = 1 m/s; then
    # R_max = 0.25 adds 30 m and 0.5 m/s.
    assert box1.high[0, col] - box0.high[0, col] == pytest.approx(60.0)
    assert box2.high[0, col] - box0.high[0, col] == pytest.approx(90.0)
    assert box2.low[0, speed] - box0.low[0, speed] == pytest.approx(-1.5)
    assert both.layout.position_margin_m == pytest.approx(90.0)
    probabilistic = GNSSDegradation(base_env(), R=0.1, model="contamination")
    assert probabilistic.layout.position_margin_m == pytest.approx(120.0)  # full kappa
