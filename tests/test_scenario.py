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


# ---------------------------------------------------------------------- numbers out of range
def test_coordinate_and_route_length_limits_are_documented_and_enforced() -> None:
    from uas_sep_env.scenario import MAX_COORDINATE_M, MAX_ROUTE_LENGTH_M

    assert MAX_COORDINATE_M == 100_000.0 and MAX_ROUTE_LENGTH_M == 1_000_000.0
    Route("edge", ((-MAX_COORDINATE_M, 0.0), (MAX_COORDINATE_M, 0.0)), 1)
    for far in (1e8, -1e8, 1e39, 100_000.5):
        with pytest.raises(ValueError, match=r"\|coordinate\| <= 100000 m") as info:
            Route("far", ((0.0, 0.0), (far, 0.0)), 1)
        assert "route 'far'" in str(info.value)
    zigzag = tuple((0.0 if i % 2 == 0 else 90_000.0, 0.0) for i in range(13))  # 12 x 90 km = 1080 km
    with pytest.raises(ValueError, match=r"route 'zz' is 1080000 m long; at most 1e\+06 m"):
        Route("zz", zigzag, 1)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"spawn_window_s": 1e300}, r"spawn_window_s must be in \(0, 86400\] s, got 1e\+300"),
        ({"min_spawn_spacing_m": 1e300}, r"min_spawn_spacing_m must be in \(100, 100000\] m, got 1e\+300"),
        ({"time_limit_s": 10**30}, r"time_limit_s must be an int in \[1, 86400\]"),
        ({"time_limit_s": 2**64}, r"time_limit_s must be an int in \[1, 86400\]"),
        ({"spawn_window_s": 10**400}, r"spawn_window_s must be a finite number"),
        ({"spawn_window_s": float("inf")}, r"spawn_window_s must be in"),
    ],
)
def test_huge_schedule_numbers_give_one_clear_error(change, match) -> None:  # type: ignore[no-untyped-def]
    d = _base()
    d.update(change)
    with pytest.raises(ValueError, match=match):
        scenario_from_dict(d)


@pytest.mark.parametrize("coordinate", ["1e8", "1e39", "1e400", "-1e300", str(10**400)])
def test_out_of_range_coordinates_in_files_name_the_route(tmp_path, coordinate) -> None:  # type: ignore[no-untyped-def]
    d = _base()
    text = json.dumps(d).replace("[-5000.0, 0.0]", f"[{coordinate}, 0.0]", 1)
    assert coordinate in text
    path = tmp_path / "far.json"
    path.write_text(text)
    with pytest.raises(ValueError, match="coordinate") as info:
        load_scenario(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("encoding", ["utf-16", "utf-16-le", "utf-16-be", "utf-32"])
@pytest.mark.parametrize("suffix", [".json", ".toml"])
def test_utf16_files_are_named_and_explained(tmp_path, encoding, suffix) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / f"s{suffix}"
    path.write_text('{"name": "x"}' if suffix == ".json" else 'name = "x"', encoding=encoding)
    with pytest.raises(ValueError, match=r"is not UTF-8 .*UTF-1|UTF-3") as info:
        load_scenario(path)
    assert str(path) in str(info.value) and "save it as UTF-8" in str(info.value)


def test_directories_and_odd_files_are_named(tmp_path) -> None:  # type: ignore[no-untyped-def]
    folder = tmp_path / "scenario.toml"
    folder.mkdir()
    with pytest.raises(ValueError, match=r"scenario file .*scenario\.toml is a directory"):
        load_scenario(folder)
    latin = tmp_path / "latin.toml"
    latin.write_bytes('name = "Zürich"'.encode("latin-1"))
    with pytest.raises(ValueError, match=r"latin\.toml is not UTF-8 text \(byte 0xfc at offset 9\)"):
        load_scenario(latin)
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(ValueError, match=r"deep\.json is not valid JSON: nested too deeply"):
        load_scenario(deep)
    listed = tmp_path / "list.json"
    listed.write_text("[1, 2]")
    with pytest.raises(TypeError, match=r"list\.json must hold one table/object at the top level, got list"):
        load_scenario(listed)
    bom = tmp_path / "bom.json"
    bom.write_bytes(b"\xef\xbb\xbf" + json.dumps(default_scenario().to_dict()).encode())
    assert load_scenario(bom) == default_scenario()  # a UTF-8 byte-order mark is harmless


def test_oversized_files_are_refused_before_reading(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from uas_sep_env.files import MAX_INPUT_BYTES

    big = tmp_path / "big.json"
    with big.open("wb") as fh:
        fh.truncate(MAX_INPUT_BYTES + 1)  # sparse: costs no disk
    with pytest.raises(ValueError, match=r"big\.json is 16777217 bytes; input files may hold at most 16777216"):
        load_scenario(big)
