"""Scenarios: route networks and spawn-schedule parameters, as validated frozen dataclasses.

A scenario is pure data. It can be built in Python, loaded from a JSON or TOML file with
:func:`load_scenario`, or drawn at random with :mod:`uas_sep_env.scenario_generator`. The
default evaluation scenario ships as ``uas_sep_env/scenarios/default.toml``.

File format (TOML shown; JSON has the same keys)::

    name = "my-airspace"
    spawn_window_s = 900          # flights spawn in [0, spawn_window_s]
    min_spawn_spacing_m = 150     # in-trail spacing guaranteed at spawn on one route
    time_limit_s = 3000           # episode truncation

    [[routes]]
    name = "west-east"
    waypoints = [[-5000, 0], [5000, 0]]   # east, north in metres; at least 2 points
    flights = 11                          # flights on this route per episode

    [[zones]]                             # optional GNSS degradation zones (urban canyons)
    name = "canyon"
    shape = "circle"                      # or "polygon" with vertices = [[e, n], ...]
    center = [0, 0]
    radius_m = 900
    intensity = 1.0                       # in [0, 1]; see uas_sep_env.zones

Limits (checked when a scenario is built, each with one error naming the field and the
allowed range): every waypoint coordinate within ``+/- MAX_COORDINATE_M`` (100 km), every
route at most ``MAX_ROUTE_LENGTH_M`` (1000 km) long, ``spawn_window_s`` in ``(0, 86400]``,
``time_limit_s`` an int in ``(spawn_window_s, 86400]``, ``min_spawn_spacing_m`` in
``(100, 100000]`` (more than the NMAC distance).

Why: the simulator keeps positions, arc lengths and separations in float32 (a 24-bit
significand). Within 100 km of the origin a float32 position resolves 2**-7 m, about 8 mm,
and an arc length of up to 1000 km resolves 2**-4 m = 6 cm, so the 100 m NMAC test and the
1 s kinematics are unaffected by rounding; at 1e8 m offsets the spacing is 8 m and NMAC
counts change, and near 1e39 m float32 overflows to inf and observations turn NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path
from typing import Any

import tomllib

from uas_sep_env.constants import MIN_SPEED_MPS, NMAC_DISTANCE_M
from uas_sep_env.files import read_json_or_toml
from uas_sep_env.validation import check_int, check_number, is_int, is_real
from uas_sep_env.zones import Zone, zone_from_dict

__all__ = ["Route", "Scenario", "load_scenario", "default_scenario", "scenario_from_dict",
           "shipped_scenario", "SHIPPED_SCENARIOS",
           "MAX_COORDINATE_M", "MAX_ROUTE_LENGTH_M", "MAX_TIME_LIMIT_S", "MAX_SPAWN_SPACING_M"]

MAX_COORDINATE_M: float = 100_000.0
"""Largest ``|east|`` or ``|north|`` of a waypoint (m): float32 positions resolve ~8 mm here
(see the module docstring)."""

MAX_ROUTE_LENGTH_M: float = 1_000_000.0
"""Longest route (m): float32 arc lengths resolve 6 cm here, far below the 1e9 m padding
sentinel of the route tables; at 36 m/s a flight takes 7.7 h to fly it."""

MAX_TIME_LIMIT_S: int = 86_400
"""Longest episode (s, one day = 86,400 steps); bounds ``spawn_window_s`` and ``time_limit_s``."""

MAX_SPAWN_SPACING_M: float = 100_000.0
"""Largest ``min_spawn_spacing_m`` (m); a spawn gap is then at most 13,334 s."""


def _coordinate(value: Any) -> float:
    try:
        return float(value)
    except OverflowError:  # an int beyond the float range
        return math.inf


@dataclass(frozen=True)
class Route:
    """A flight route: a polyline of waypoints flown in order.

    Args:
        name: Label used in plots and reports.
        waypoints: ``((east_m, north_m), ...)``, at least two points, no zero-length segment.
        flights: Number of flights spawned on this route each episode (>= 1).
    """

    name: str
    waypoints: tuple[tuple[float, float], ...]
    flights: int

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"route name must be a non-empty string, got {self.name!r}")
        if isinstance(self.waypoints, str | bytes | dict):
            raise TypeError(f"route {self.name!r}: waypoints must be a sequence of (east_m, north_m) pairs")
        raw = tuple(self.waypoints)
        if len(raw) < 2:
            raise ValueError(
                f"route {self.name!r}: waypoints must hold at least 2 points, got {len(raw)}"
            )
        points = []
        for p in raw:
            pair = tuple(p) if isinstance(p, list | tuple) or hasattr(p, "__array__") else (p,)
            if len(pair) != 2:
                raise ValueError(
                    f"route {self.name!r}: each waypoint must be a finite (east_m, north_m) "
                    f"pair, got {p!r}"
                )
            if not all(is_real(c) for c in pair):
                raise TypeError(f"route {self.name!r}: waypoint coordinates must be numbers, got {p!r}")
            point = tuple(_coordinate(c) for c in pair)
            if not all(math.isfinite(c) and abs(c) <= MAX_COORDINATE_M for c in point):
                raise ValueError(
                    f"route {self.name!r}: each waypoint must be a finite (east_m, north_m) "
                    f"pair with every |coordinate| <= {MAX_COORDINATE_M:g} m (float32 positions keep "
                    f"sub-centimetre resolution there), got {p!r}"
                )
            points.append(point)
        for a, b in zip(points[:-1], points[1:], strict=True):
            if math.dist(a, b) < 1.0:
                raise ValueError(
                    f"route {self.name!r}: consecutive waypoints {a} and {b} are less than 1 m "
                    "apart (zero-length segment)"
                )
        object.__setattr__(self, "waypoints", tuple(points))
        if self.length_m > MAX_ROUTE_LENGTH_M:
            raise ValueError(f"route {self.name!r} is {self.length_m:.0f} m long; at most {MAX_ROUTE_LENGTH_M:g} m "
                             "(float32 arc lengths keep sub-decimetre resolution up to there)")
        if not is_int(self.flights):
            raise TypeError(f"route {self.name!r}: flights must be an int >= 1, got "
                            f"{type(self.flights).__name__} {self.flights!r}")
        if self.flights < 1:
            raise ValueError(f"route {self.name!r}: flights must be an int >= 1, got {self.flights!r}")
        object.__setattr__(self, "flights", int(self.flights))

    @property
    def length_m(self) -> float:
        """Route length along the polyline, metres."""
        return sum(math.dist(a, b) for a, b in zip(self.waypoints[:-1], self.waypoints[1:], strict=True))


@dataclass(frozen=True)
class Scenario:
    """A route network and its spawn schedule parameters.

    Args:
        name: Label.
        routes: The routes; each route's flights spawn at its first waypoint.
        spawn_window_s: Flights spawn at whole seconds in ``[0, spawn_window_s]``; in
            ``(0, MAX_TIME_LIMIT_S]``.
        min_spawn_spacing_m: Guaranteed in-trail spacing at spawn on one route. Successive
            spawns on a route are at least ``min_spawn_spacing_m / MIN_SPEED_MPS`` seconds
            apart, so even a leader flying the slowest speed is this far ahead; must exceed
            the NMAC distance so no flight is born in conflict; at most ``MAX_SPAWN_SPACING_M``.
        time_limit_s: Episode truncation time (int, s), in ``(spawn_window_s, MAX_TIME_LIMIT_S]``.
        zones: GNSS degradation zones (:class:`~uas_sep_env.zones.Zone`, default none), read
            by the zone-aware threat models and drawn by the renderer.
    """

    name: str
    routes: tuple[Route, ...]
    spawn_window_s: float = 900.0
    min_spawn_spacing_m: float = 150.0
    time_limit_s: int = 3000
    zones: tuple[Zone, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise TypeError(f"scenario name must be a non-empty string, got {self.name!r}")
        routes = tuple(self.routes)
        if not routes:
            raise ValueError("scenario routes must hold at least one route")
        for r in routes:
            if not isinstance(r, Route):
                raise TypeError(f"scenario routes must be Route objects, got {type(r).__name__}")
        object.__setattr__(self, "routes", routes)
        if isinstance(self.zones, str | bytes | dict):
            raise TypeError("scenario zones must be a sequence of Zone objects")
        zones = tuple(self.zones)
        for z in zones:
            if not isinstance(z, Zone):
                raise TypeError(f"scenario zones must be Zone objects, got {type(z).__name__}")
        if len({z.name for z in zones}) != len(zones):
            raise ValueError("scenario zones must have distinct names")
        object.__setattr__(self, "zones", zones)
        object.__setattr__(self, "spawn_window_s", check_number(
            self.spawn_window_s, "spawn_window_s", 0.0, MAX_TIME_LIMIT_S, "s", low_open=True))
        try:
            spacing = check_number(self.min_spawn_spacing_m, "min_spawn_spacing_m", NMAC_DISTANCE_M,
                                   MAX_SPAWN_SPACING_M, "m", low_open=True)
        except ValueError as exc:
            raise ValueError(f"{exc} (more than the NMAC distance, so no flight is born in conflict)") from None
        object.__setattr__(self, "min_spawn_spacing_m", spacing)
        object.__setattr__(self, "time_limit_s", check_int(self.time_limit_s, "time_limit_s", 1, MAX_TIME_LIMIT_S))
        if self.time_limit_s <= self.spawn_window_s:
            raise ValueError(
                f"time_limit_s must exceed spawn_window_s={self.spawn_window_s}, got {self.time_limit_s}"
            )
        gap = self.spawn_gap_s
        for r in routes:
            needed = (r.flights - 1) * gap
            if needed > self.spawn_window_s:
                raise ValueError(
                    f"route {r.name!r}: {r.flights} flights need a spawn window of at least "
                    f"{needed:.0f} s at {gap} s spacing, but spawn_window_s={self.spawn_window_s}"
                )
        origins = [r.waypoints[0] for r in routes]
        for i in range(len(origins)):
            for j in range(i + 1, len(origins)):
                if math.dist(origins[i], origins[j]) <= self.min_spawn_spacing_m:
                    raise ValueError(
                        f"routes {routes[i].name!r} and {routes[j].name!r} start "
                        f"{math.dist(origins[i], origins[j]):.0f} m apart; origins must be more "
                        f"than min_spawn_spacing_m={self.min_spawn_spacing_m} m apart"
                    )

    @property
    def n_flights(self) -> int:
        """Flights per episode (the number of aircraft slots)."""
        return sum(r.flights for r in self.routes)

    @property
    def spawn_gap_s(self) -> int:
        """Minimum time between successive spawns on one route, whole seconds."""
        return math.ceil(self.min_spawn_spacing_m / MIN_SPEED_MPS)

    @property
    def max_route_length_m(self) -> float:
        """Length of the longest route, metres."""
        return max(r.length_m for r in self.routes)

    @property
    def max_waypoints(self) -> int:
        """Most waypoints on any route."""
        return max(len(r.waypoints) for r in self.routes)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form, the inverse of :func:`scenario_from_dict` (``zones`` only when
        there are any)."""
        out = {
            "name": self.name,
            "spawn_window_s": self.spawn_window_s,
            "min_spawn_spacing_m": self.min_spawn_spacing_m,
            "time_limit_s": self.time_limit_s,
            "routes": [
                {"name": r.name, "waypoints": [list(p) for p in r.waypoints], "flights": r.flights}
                for r in self.routes
            ],
        }
        if self.zones:
            out["zones"] = [z.to_dict() for z in self.zones]
        return out


def _check_keys(data: Any, allowed: set[str], required: set[str], where: str) -> None:
    if not isinstance(data, dict):
        raise TypeError(f"{where} must be a table/object, got {type(data).__name__}")
    unknown = set(data) - allowed
    if unknown:
        raise TypeError(f"{where}: unknown keys {sorted(unknown)}; allowed: {sorted(allowed)}")
    missing = required - set(data)
    if missing:
        raise ValueError(f"{where}: missing required keys {sorted(missing)}")


def scenario_from_dict(data: dict[str, Any]) -> Scenario:
    """Build a :class:`Scenario` from plain data, rejecting unknown or missing keys."""
    scenario_keys = {f.name for f in fields(Scenario)}
    _check_keys(data, scenario_keys, {"name", "routes"}, "scenario")
    route_keys = {f.name for f in fields(Route)}
    raw_routes = data["routes"]
    if not isinstance(raw_routes, list):
        raise TypeError(f"scenario routes must be a list, got {type(raw_routes).__name__}")
    routes = []
    for i, raw in enumerate(raw_routes):
        _check_keys(raw, route_keys, route_keys, f"route #{i}")
        waypoints = raw["waypoints"]
        if not isinstance(waypoints, list | tuple) or not all(
            isinstance(p, list | tuple) for p in waypoints
        ):
            raise ValueError(f"route #{i}: waypoints must be a list of [east_m, north_m] pairs")
        for p in waypoints:
            if not all(is_real(c) for c in p):
                raise ValueError(f"route #{i}: waypoint coordinates must be numbers, got {p!r}")
        routes.append(Route(name=raw["name"], waypoints=tuple(tuple(p) for p in waypoints),
                            flights=raw["flights"]))
    raw_zones = data.get("zones", [])
    if not isinstance(raw_zones, list):
        raise ValueError(f"scenario zones must be a list of tables, got {type(raw_zones).__name__}")
    zones = tuple(zone_from_dict(z, f"zone #{i}") for i, z in enumerate(raw_zones))
    kwargs = {k: v for k, v in data.items() if k not in ("routes", "zones")}
    for key in ("spawn_window_s", "min_spawn_spacing_m"):
        if key in kwargs:
            if not is_real(kwargs[key]):
                raise TypeError(f"{key} must be a number, got {kwargs[key]!r}")
    return Scenario(routes=tuple(routes), zones=zones, **kwargs)


def load_scenario(path: str | Path) -> Scenario:
    """Load a scenario from a ``.json`` or ``.toml`` file.

    Raises:
        FileNotFoundError: no such file.
        ValueError / TypeError: unknown extension, unparsable file, unknown or missing keys,
            or values out of range (see :class:`Scenario` and :class:`Route`), with the file
            name in the message.
    """
    path = Path(path)
    data = read_json_or_toml(path, "scenario")
    try:
        return scenario_from_dict(data)
    except (TypeError, ValueError) as exc:
        raise type(exc)(f"scenario file {path}: {exc}") from exc


def default_scenario() -> Scenario:
    """The fixed evaluation scenario shipped with the package (``scenarios/default.toml``)."""
    text = resources.files("uas_sep_env.scenarios").joinpath("default.toml").read_text()
    return scenario_from_dict(tomllib.loads(text))


SHIPPED_SCENARIOS: tuple[str, ...] = ("default", "urban_canyons")
"""Scenario files shipped in ``uas_sep_env/scenarios`` (:func:`shipped_scenario`)."""


def shipped_scenario(name: str) -> Scenario:
    """A scenario shipped with the package by name: ``"default"`` or ``"urban_canyons"``
    (the default airspace with GNSS degradation zones at its crossings and merges)."""
    if name not in SHIPPED_SCENARIOS:
        raise ValueError(f"unknown shipped scenario {name!r}; choose one of {SHIPPED_SCENARIOS}")
    text = resources.files("uas_sep_env.scenarios").joinpath(f"{name}.toml").read_text()
    return scenario_from_dict(tomllib.loads(text))
