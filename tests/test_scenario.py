"""Scenario dataclasses, file loading and validation."""

from __future__ import annotations

import json

import pytest

from uas_sep_env.scenario import Route, Scenario, default_scenario, load_scenario, scenario_from_dict


def test_default_scenario_shape() -> None:
    s = default_scenario()
    assert s.n_flights == 65
    assert len(s.routes) == 6
    assert all(8000 <= r.length_m <= 12000 for r in s.routes)


@pytest.mark.parametrize("suffix", [".json", ".toml"])
def test_round_trip_through_files(tmp_path, suffix) -> None:  # type: ignore[no-untyped-def]
    s = default_scenario()
    path = tmp_path / f"s{suffix}"
    if suffix == ".json":
        path.write_text(json.dumps(s.to_dict()))
    else:
        lines = [f'name = "{s.name}"', f"spawn_window_s = {s.spawn_window_s}",
                 f"min_spawn_spacing_m = {s.min_spawn_spacing_m}", f"time_limit_s = {s.time_limit_s}"]
        for r in s.routes:
            lines += ["[[routes]]", f'name = "{r.name}"',
                      f"waypoints = {[list(p) for p in r.waypoints]}", f"flights = {r.flights}"]
        path.write_text("\n".join(lines))
    assert load_scenario(path) == s


def _base() -> dict:
    return default_scenario().to_dict()


@pytest.mark.parametrize(
    ("mutate", "error", "match"),
    [
        (lambda d: d.pop("routes"), ValueError, "missing required keys"),
        (lambda d: d.update(colour="red"), TypeError, "unknown keys"),
        (lambda d: d["routes"][0].update(speed=3), TypeError, "unknown keys"),
        (lambda d: d["routes"][0].pop("flights"), ValueError, "missing required keys"),
        (lambda d: d["routes"][0].update(waypoints=[[0, 0]]), ValueError, "at least 2 points"),
        (lambda d: d["routes"][0].update(waypoints=[[0, 0], [0, 0]]), ValueError, "zero-length"),
        (lambda d: d["routes"][0].update(waypoints=[[0, 0], ["a", 1]]), ValueError, "numbers"),
        (lambda d: d["routes"][0].update(flights=0), ValueError, "flights must be an int >= 1"),
        (lambda d: d["routes"][0].update(flights=-3), ValueError, "flights must be an int >= 1"),
        (lambda d: d.update(spawn_window_s=-5), ValueError, "spawn_window_s"),
        (lambda d: d.update(min_spawn_spacing_m=-150), ValueError, "min_spawn_spacing_m"),
        (lambda d: d.update(min_spawn_spacing_m=50), ValueError, "NMAC distance"),
        (lambda d: d.update(time_limit_s=10), ValueError, "time_limit_s"),
        (lambda d: d.update(spawn_window_s=100), ValueError, "spawn window of at least"),
        (lambda d: d["routes"][1].update(waypoints=[[-5000, 10], [0, 0]]), ValueError, "start"),
    ],
)
def test_bad_scenarios_are_rejected(mutate, error, match) -> None:  # type: ignore[no-untyped-def]
    d = _base()
    mutate(d)
    with pytest.raises(error, match=match):
        scenario_from_dict(d)


def test_bad_files(tmp_path) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(FileNotFoundError):
        load_scenario(tmp_path / "missing.toml")
    with pytest.raises(ValueError, match=r"\.json or \.toml"):
        load_scenario(tmp_path / "scenario.yaml")
    broken = tmp_path / "broken.toml"
    broken.write_text("name = [unclosed")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_scenario(broken)
    broken_json = tmp_path / "broken.json"
    broken_json.write_text("{")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_scenario(broken_json)


def test_route_validation_in_python() -> None:
    with pytest.raises(ValueError, match="finite"):
        Route("r", ((0.0, 0.0), (float("nan"), 1.0)), 1)
    with pytest.raises(TypeError, match="Route objects"):
        Scenario("s", ("not a route",))  # type: ignore[arg-type]
