"""Shared boundary checks and the sensing configuration: NumPy scalars are numbers, bools
never are, and every number is range-checked with one clear error."""

from __future__ import annotations

import numpy as np
import pytest

from uas_sep_env.apps.experiments import EnvSpec, SweepDefinition
from uas_sep_env.config import MAX_NUM_INTRUDERS, MAX_SENSING_RANGE_M, SensingConfig
from uas_sep_env.scenario import Route, Scenario
from uas_sep_env.validation import (
    check_int,
    check_nonnegative,
    check_open_unit_interval,
    check_positive,
    check_unit_interval,
)

NUMPY_INTS = [np.int8(3), np.int16(3), np.int32(3), np.int64(3), np.uint8(3), np.uint64(3)]
NUMPY_FLOATS = [np.float16(0.5), np.float32(0.5), np.float64(0.5)]
BOOLS = [True, False, np.bool_(True), np.bool_(False)]


@pytest.mark.parametrize("value", NUMPY_INTS + [3])
def test_check_int_accepts_numpy_integers(value) -> None:  # type: ignore[no-untyped-def]
    out = check_int(value, "n", 1, 10)
    assert out == 3 and type(out) is int


@pytest.mark.parametrize("value", BOOLS + [3.0, np.float64(3.0), "3", None])
def test_check_int_rejects_bools_floats_and_text(value) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(TypeError, match="n must be an int"):
        check_int(value, "n")


def test_check_int_range_names_parameter_value_and_range() -> None:
    with pytest.raises(ValueError, match=r"n must be an int in \[1, 10\], got 11"):
        check_int(11, "n", 1, 10)
    with pytest.raises(ValueError, match=r"n must be >= 0, got -1"):
        check_int(-1, "n", 0)
    with pytest.raises(ValueError, match=r"n must be <= 5, got 6"):
        check_int(6, "n", high=5)


@pytest.mark.parametrize("check", [check_unit_interval, check_open_unit_interval, check_positive, check_nonnegative])
@pytest.mark.parametrize("value", NUMPY_FLOATS)
def test_float_checks_accept_numpy_floats(check, value) -> None:  # type: ignore[no-untyped-def]
    out = check(value, "x")
    assert out == 0.5 and type(out) is float


@pytest.mark.parametrize("check", [check_unit_interval, check_open_unit_interval, check_positive, check_nonnegative])
@pytest.mark.parametrize("value", BOOLS)
def test_float_checks_reject_bools(check, value) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(TypeError, match="x must be a real number"):
        check(value, "x")


@pytest.mark.parametrize("check", [check_unit_interval, check_positive, check_nonnegative])
def test_huge_integers_are_a_range_error_not_an_overflow(check) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match="x must be"):
        check(10**400, "x")


def test_numpy_scalars_in_specs_scenarios_and_sensing() -> None:
    sensing = SensingConfig(sensing_range_m=np.float32(500.0), num_intruders=np.int64(4))
    assert sensing == SensingConfig(500.0, 4) and type(sensing.num_intruders) is int
    sweep = SweepDefinition(name="np", R=(np.float32(0.5), np.int64(1)), episodes=np.int64(3), seed=np.uint32(2),
                            filters=("none",))
    assert sweep.episodes == 3 and sweep.seed == 2 and sweep.R == (0.5, 1.0)
    assert SweepDefinition(name="np", R=np.float32(0.25), filters=("none",)).R == (0.25,)
    assert EnvSpec(num_intruders=np.int32(4), sensing_range_m=np.float64(500)).num_intruders == 4
    route = Route("r", ((np.int64(0), np.float32(0.0)), (np.float64(1000.0), 0)), np.int64(2))
    assert route.flights == 2 and type(route.flights) is int
    scenario = Scenario("s", (route,), spawn_window_s=np.float32(100.0), min_spawn_spacing_m=np.int64(150),
                        time_limit_s=np.int64(600))
    assert scenario.time_limit_s == 600 and type(scenario.time_limit_s) is int


@pytest.mark.parametrize("build", [
    lambda: SensingConfig(num_intruders=True),
    lambda: SensingConfig(num_intruders=np.bool_(True)),
    lambda: SensingConfig(sensing_range_m=True),
    lambda: SweepDefinition(name="b", R=(0.0,), episodes=True, filters=("none",)),
    lambda: SweepDefinition(name="b", R=(0.0,), seed=np.bool_(False), filters=("none",)),
    lambda: EnvSpec(num_intruders=np.bool_(True)),
    lambda: Route("r", ((0.0, 0.0), (1000.0, 0.0)), True),
    lambda: Route("r", ((0.0, 0.0), (True, 0.0)), 1),
    lambda: Route("r", (("0", "0"), ("1000", "0")), 1),
    lambda: Scenario("s", (Route("r", ((0.0, 0.0), (1000.0, 0.0)), 1),), time_limit_s=True),
    lambda: Scenario("s", (Route("r", ((0.0, 0.0), (1000.0, 0.0)), 1),), spawn_window_s="900"),
])
def test_bools_and_text_are_never_numbers(build) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(TypeError):
        build()


def test_sensing_is_bounded() -> None:
    assert MAX_NUM_INTRUDERS == 64 and MAX_SENSING_RANGE_M == 50_000.0
    SensingConfig(sensing_range_m=MAX_SENSING_RANGE_M, num_intruders=MAX_NUM_INTRUDERS)
    with pytest.raises(ValueError, match=r"num_intruders must be an int in \[1, 64\], got 1000000"):
        SensingConfig(num_intruders=10**6)
    with pytest.raises(ValueError, match=r"sensing_range_m must be in \(0, 50000\] m, got 1e\+06"):
        SensingConfig(sensing_range_m=1e6)
    with pytest.raises(ValueError, match="env.num_intruders"):
        EnvSpec(num_intruders=65)
    with pytest.raises(ValueError, match="env.sensing_range_m"):
        EnvSpec(sensing_range_m=60_000.0)


def test_zone_polygons_must_be_simple() -> None:
    from uas_sep_env.zones import Zone

    Zone("square", "polygon", vertices=[[0, 0], [100, 0], [100, 100], [0, 100]])
    Zone("concave", "polygon", vertices=[[0, 0], [100, 0], [50, 20], [100, 100], [0, 100]])
    for vertices, message in (([[0, 0], [200, 100], [200, 0], [0, 200]], "cross or touch"),
                              ([[0, 0], [100, 0], [100, 100], [0, 100], [100, 0]], "repeats a vertex"),
                              ([[0, 0], [100, 0], [50, 0], [50, 100]], "folds back"),
                              ([[0, 0], [100, 0], [100, 100], [50, 0], [0, 100]], "cross or touch")):
        with pytest.raises(ValueError, match=message):
            Zone("bad", "polygon", vertices=vertices)
