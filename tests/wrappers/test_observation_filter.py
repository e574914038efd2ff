"""ObservationFilter: hands the policy o*, widens its space, validates its arguments."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from uas_sep_env.wrappers import GNSSDegradation, ObservationFilter
from wrapper_cases import actions, base_env

from uas_sep_env.filters.worst_case import worst_case_observation


@pytest.mark.parametrize("solver", ["paper", "exact"])
def test_hands_the_policy_the_worst_case(solver: str) -> None:
    inner = GNSSDegradation(base_env(), R=0.3)
    env = ObservationFilter(GNSSDegradation(base_env(), R=0.3), R_max=0.5, solver=solver)
    o_inner, _ = inner.reset(seed=2)
    o_outer, _ = env.reset(seed=2)
    layout = inner.layout
    changed = 0
    for action in actions(env.unwrapped.n_flights, 40):
        rows = torch.from_numpy(o_inner["observation"])
        expected = worst_case_observation(layout, rows, 0.5, solver=solver)
        assert np.array_equal(o_outer["observation"], expected.numpy())
        changed += int((o_outer["observation"] != o_inner["observation"]).any())
        o_inner, *_ = inner.step(action)
        o_outer, *_ = env.step(action)
    assert changed > 10


def test_R_max_zero_is_identity() -> None:
    bare, env = base_env(), ObservationFilter(base_env(), R_max=0.0)
    o0, _ = bare.reset(seed=1)
    o1, _ = env.reset(seed=1)
    for action in actions(bare.unwrapped.n_flights, 30):
        assert np.array_equal(o0["observation"], o1["observation"])
        o0, *_ = bare.step(action)
        o1, *_ = env.step(action)


@pytest.mark.parametrize(("kwargs", "error"), [
    ({"R_max": -0.1}, ValueError), ({"R_max": 1.5}, ValueError), ({"R_max": [0.5]}, TypeError),
    ({"R_max": 0.5, "alpha_s": -1.0}, ValueError), ({"R_max": 0.5, "solver": "lp"}, ValueError),
    ({"R_max": 0.5, "bounds": {"kappa_pos_m": -5.0}}, ValueError),
])
def test_bad_arguments(kwargs: dict, error: type) -> None:
    with pytest.raises(error):
        ObservationFilter(base_env(), **kwargs)
