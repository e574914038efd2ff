"""CBFActionFilter: filters against the observation it returned, reports in info."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from uas_sep_env.wrappers import CBFActionFilter, GNSSDegradation, ObservationFilter
from wrapper_cases import actions, base_env

from uas_sep_env.filters import CBFSafetyFilter


def test_applies_the_filtered_action_and_reports_it() -> None:
    env = CBFActionFilter(GNSSDegradation(base_env(), R=0.5), R_max=0.5)
    twin = GNSSDegradation(base_env(), R=0.5)  # replays the filtered actions
    obs, _ = env.reset(seed=7)
    twin_obs, _ = twin.reset(seed=7)
    standalone = CBFSafetyFilter(R_max=0.5, layout=twin.layout)
    overrides = decisions = 0
    for nominal in actions(env.unwrapped.n_flights, 80):
        expected, report = standalone.filter(twin_obs["observation"], nominal,
                                             active=twin_obs["active"].astype(bool))
        obs, _, terminated, truncated, info = env.step(nominal)
        cbf = info["cbf"]
        assert np.array_equal(cbf["nominal_action"], nominal)
        assert np.array_equal(cbf["filtered_action"], expected)
        assert np.array_equal(cbf["overridden"], report.overridden)
        assert np.array_equal(cbf["infeasible"], report.infeasible)
        assert np.array_equal(cbf["min_barrier"], report.min_barrier)
        assert cbf["decisions"] == int(twin_obs["active"].sum())
        changed = cbf["filtered_action"] != cbf["nominal_action"]
        assert np.array_equal(changed, cbf["overridden"])
        assert not (cbf["overridden"] & ~twin_obs["active"].astype(bool)).any()
        twin_obs, _, _, _, twin_info = twin.step(cbf["filtered_action"])
        assert np.array_equal(info["positions_m"], twin_info["positions_m"])
        overrides += int(cbf["overridden"].sum())
        decisions += cbf["decisions"]
        assert not (terminated or truncated)
    assert overrides > 0
    assert env.override_rate == pytest.approx(overrides / decisions)


def test_episode_rates_at_the_end() -> None:
    env = CBFActionFilter(gym.wrappers.TimeLimit(base_env(), 40), R_max=1.0)
    env.reset(seed=0)
    counts = np.zeros(3)
    for nominal in actions(env.unwrapped.n_flights, 40):
        _, _, terminated, truncated, info = env.step(nominal)
        cbf = info["cbf"]
        counts += (cbf["decisions"], cbf["overridden"].sum(), cbf["infeasible"].sum())
        if terminated or truncated:
            break
    episode = info["cbf_episode"]
    assert episode["decisions"] == counts[0]
    assert episode["override_rate"] == pytest.approx(counts[1] / counts[0])
    assert episode["infeasibility_rate"] == pytest.approx(counts[2] / counts[0])
    env.reset()
    assert np.isnan(env.override_rate)


def test_filters_against_the_observation_it_returned() -> None:
    # Outside an ObservationFilter, the CBF still sees the degraded observation (not o*):
    # its decisions equal those of the same stack without the outer filter.
    outer = ObservationFilter(CBFActionFilter(GNSSDegradation(base_env(), R=0.5), 0.5), 0.5)
    plain = CBFActionFilter(GNSSDegradation(base_env(), R=0.5), 0.5)
    outer.reset(seed=3)
    plain.reset(seed=3)
    for nominal in actions(plain.unwrapped.n_flights, 50):
        *_, i0 = outer.step(nominal)
        *_, i1 = plain.step(nominal)
        for key in ("filtered_action", "overridden", "infeasible", "min_barrier"):
            assert np.array_equal(i0["cbf"][key], i1["cbf"][key])


def test_safe_nominal_actions_are_kept_at_R_max_zero_far_apart() -> None:
    env = CBFActionFilter(base_env(), R_max=0.0)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.ones(env.unwrapped.n_flights, dtype=np.int64))
    assert not info["cbf"]["overridden"].any()  # one aircraft, nobody in view


def test_errors() -> None:
    env = CBFActionFilter(base_env(), R_max=0.5)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.ones(env.unwrapped.n_flights, dtype=np.int64))
    env.reset(seed=0)
    with pytest.raises(TypeError):
        env.step(np.ones(env.unwrapped.n_flights))
    with pytest.raises(ValueError):
        env.step(np.full(env.unwrapped.n_flights, 3))
    for kwargs, error in [({"R_max": 2.0}, ValueError), ({"R_max": 0.5, "gamma": 0.0}, ValueError),
                          ({"R_max": 0.5, "gamma": 1.0}, ValueError),
                          ({"R_max": 0.5, "alpha_s": 0.0}, ValueError),
                          ({"R_max": 0.5, "solver": "mpc"}, ValueError),
                          ({"R_max": torch.tensor(float("nan"))}, ValueError)]:
        with pytest.raises(error):
            CBFActionFilter(base_env(), **kwargs)
