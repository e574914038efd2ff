"""GNSS degradation zones: circles and polygons of the airspace with their own intensity.

Urban canyons, tall buildings and jammed areas degrade the aircraft flying *through* them;
open areas do not. A scenario file lists its zones (``[[zones]]`` tables, see
:mod:`uas_sep_env.scenario`), threat models read the zone intensity at each aircraft's true
position through :attr:`uas_sep_env.stages.StageContext.zones`, and the renderer draws them.

File format (TOML; JSON has the same keys)::

    [[zones]]
    name = "canyon-centre"
    shape = "circle"              # "circle" or "polygon"
    center = [0, 0]               # east, north (m)
    radius_m = 900
    intensity = 1.0               # in [0, 1]; the stage's own parameters scale it

    [[zones]]
    name = "high-rise-strip"
    shape = "polygon"
    vertices = [[-4000, -400], [4000, -400], [4000, 400], [-4000, 400]]
    intensity = 0.6

The intensity at a point is the largest intensity of the zones containing it (0 outside
every zone); a point on a zone's boundary counts as inside a circle and follows the even-odd
rule of the polygon.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch

from uas_sep_env.validation import check_number, is_real

__all__ = ["Zone", "ZoneMap", "zone_from_dict", "zone_intensity", "ZONE_SHAPES"]

ZONE_SHAPES: tuple[str, ...] = ("circle", "polygon")
_MAX_COORDINATE_M = 100_000.0  # as for waypoints (uas_sep_env.scenario.MAX_COORDINATE_M)


def _point(value: Any, where: str) -> tuple[float, float]:
    if not isinstance(value, list | tuple) or len(value) != 2 or not all(is_real(c) for c in value):
        raise ValueError(f"{where} must be an [east_m, north_m] pair of numbers, got {value!r}")
    point = (float(value[0]), float(value[1]))
    if not all(math.isfinite(c) and abs(c) <= _MAX_COORDINATE_M for c in point):
        raise ValueError(f"{where} must be finite with |coordinate| <= {_MAX_COORDINATE_M:g} m, got {value!r}")
    return point


MAX_POLYGON_VERTICES = 1024
"""Most vertices of a zone polygon (the simplicity check compares every pair of edges)."""


def _orientation(a: tuple[float, float], b: tuple[float, float], c: tuple[float, float]) -> int:
    """Sign of the cross product (b - a) x (c - a): 1 counter-clockwise, -1 clockwise, 0 collinear."""
    cross = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
    return (cross > 0) - (cross < 0)


def _on_segment(a: tuple[float, float], b: tuple[float, float], p: tuple[float, float]) -> bool:
    """Whether ``p``, collinear with ``a b``, lies within the segment's bounding box."""
    return min(a[0], b[0]) <= p[0] <= max(a[0], b[0]) and min(a[1], b[1]) <= p[1] <= max(a[1], b[1])


def _segments_meet(a: tuple[float, float], b: tuple[float, float], c: tuple[float, float],
                   d: tuple[float, float]) -> bool:
    """Whether the closed segments ``a b`` and ``c d`` share a point (touching counts)."""
    o1, o2, o3, o4 = _orientation(a, b, c), _orientation(a, b, d), _orientation(c, d, a), _orientation(c, d, b)
    if o1 != o2 and o3 != o4:
        return True
    return ((o1 == 0 and _on_segment(a, b, c)) or (o2 == 0 and _on_segment(a, b, d))
            or (o3 == 0 and _on_segment(c, d, a)) or (o4 == 0 and _on_segment(c, d, b)))


def _check_simple(points: tuple[tuple[float, float], ...], where: str) -> None:
    """Refuse a polygon that is not simple: repeated vertices, an edge that folds back onto
    the previous one, or two edges that are not neighbours and cross or touch.

    Raises:
        ValueError: naming the vertices or edges at fault.
    """
    n = len(points)
    if n > MAX_POLYGON_VERTICES:
        raise ValueError(f"{where}: a polygon may have at most {MAX_POLYGON_VERTICES} vertices, got {n}")
    if len(set(points)) != n:
        raise ValueError(f"{where}: the polygon repeats a vertex; a zone polygon must be simple")
    for i in range(n):
        a, b, c = points[i - 1], points[i], points[(i + 1) % n]
        if _orientation(a, b, c) == 0 and (a[0] - b[0]) * (c[0] - b[0]) + (a[1] - b[1]) * (c[1] - b[1]) > 0:
            raise ValueError(f"{where}: the polygon folds back on itself at vertex #{i}; a zone polygon must be simple")
    for i in range(n):
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue  # neighbours through the closing edge
            if _segments_meet(points[i], points[(i + 1) % n], points[j], points[(j + 1) % n]):
                raise ValueError(f"{where}: edges #{i} and #{j} of the polygon cross or touch (it is self-"
                                 "intersecting); a zone polygon must be simple")


@dataclass(frozen=True)
class Zone:
    """One degradation zone.

    Args:
        name: Label (plots, reports).
        shape: ``"circle"`` (``center`` and ``radius_m``) or ``"polygon"`` (``vertices``).
        intensity: Degradation intensity in [0, 1] inside the zone.
        center: ``(east_m, north_m)`` of a circle.
        radius_m: Radius of a circle, in ``(0, 100000]`` m.
        vertices: ``((east_m, north_m), ...)``, at least 3 points, of a simple polygon
            (closed implicitly).
    """

    name: str
    shape: str
    intensity: float = 1.0
    center: tuple[float, float] | None = None
    radius_m: float | None = None
    vertices: tuple[tuple[float, float], ...] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"zone name must be a non-empty string, got {self.name!r}")
        where = f"zone {self.name!r}"
        if self.shape not in ZONE_SHAPES:
            raise ValueError(f"{where}: shape must be one of {ZONE_SHAPES}, got {self.shape!r}")
        object.__setattr__(self, "intensity", check_number(self.intensity, f"{where}: intensity", 0.0, 1.0))
        if self.shape == "circle":
            if self.center is None or self.radius_m is None or self.vertices is not None:
                raise ValueError(f"{where}: a circle needs center and radius_m (and no vertices)")
            object.__setattr__(self, "center", _point(self.center, f"{where}: center"))
            object.__setattr__(self, "radius_m", check_number(
                self.radius_m, f"{where}: radius_m", 0.0, _MAX_COORDINATE_M, "m", low_open=True))
        else:
            if self.vertices is None or self.center is not None or self.radius_m is not None:
                raise ValueError(f"{where}: a polygon needs vertices (and no center or radius_m)")
            if isinstance(self.vertices, str | bytes | dict) or len(tuple(self.vertices)) < 3:
                raise ValueError(f"{where}: vertices must hold at least 3 [east_m, north_m] points")
            points = tuple(_point(p, f"{where}: vertex #{i}") for i, p in enumerate(self.vertices))
            area = 0.5 * sum(a[0] * b[1] - b[0] * a[1] for a, b in zip(points, points[1:] + points[:1], strict=True))
            if abs(area) < 1.0:
                raise ValueError(f"{where}: the polygon has (almost) zero area ({area:g} m^2)")
            _check_simple(points, where)
            object.__setattr__(self, "vertices", points)

    def to_dict(self) -> dict[str, Any]:
        """Plain data (the inverse of :func:`zone_from_dict`)."""
        out: dict[str, Any] = {"name": self.name, "shape": self.shape, "intensity": self.intensity}
        if self.shape == "circle":
            assert self.center is not None
            out.update(center=list(self.center), radius_m=self.radius_m)
        else:
            assert self.vertices is not None
            out["vertices"] = [list(p) for p in self.vertices]
        return out


_ZONE_KEYS = {"name", "shape", "intensity", "center", "radius_m", "vertices"}


def zone_from_dict(data: Any, where: str = "zone") -> Zone:
    """A :class:`Zone` from a ``[[zones]]`` table.

    Raises:
        TypeError: not a table, or unknown keys.
        ValueError: missing keys, an unknown shape, or values out of range.
    """
    if not isinstance(data, dict):
        raise TypeError(f"{where} must be a table/object, got {type(data).__name__}")
    unknown = set(data) - _ZONE_KEYS
    if unknown:
        raise ValueError(f"{where}: unknown keys {sorted(unknown)}; allowed: {sorted(_ZONE_KEYS)}")
    missing = {"name", "shape"} - set(data)
    if missing:
        raise ValueError(f"{where}: missing required keys {sorted(missing)}")
    vertices = data.get("vertices")
    if vertices is not None and not isinstance(vertices, list | tuple):
        raise ValueError(f"{where}: vertices must be a list of [east_m, north_m] points")
    return Zone(name=data["name"], shape=data["shape"], intensity=data.get("intensity", 1.0),
                center=tuple(data["center"]) if isinstance(data.get("center"), list | tuple) else data.get("center"),
                radius_m=data.get("radius_m"),
                vertices=tuple(tuple(p) if isinstance(p, list | tuple) else p for p in vertices)
                if vertices is not None else None)


def zone_intensity(zones: Sequence[Zone], position_m: torch.Tensor) -> torch.Tensor:
    """The zone intensity at positions ``(..., 2)`` (m): the largest intensity of the zones
    containing each point, 0 outside all; shape ``(...)``, dtype of ``position_m``."""
    out = position_m.new_zeros(position_m.shape[:-1])
    x, y = position_m[..., 0], position_m[..., 1]
    for zone in zones:
        if zone.shape == "circle":
            assert zone.center is not None and zone.radius_m is not None
            inside = (x - zone.center[0]) ** 2 + (y - zone.center[1]) ** 2 <= zone.radius_m ** 2
        else:
            assert zone.vertices is not None
            inside = torch.zeros_like(out, dtype=torch.bool)
            pts = zone.vertices
            for (xi, yi), (xj, yj) in zip(pts, pts[1:] + pts[:1], strict=True):
                if yi == yj:
                    continue  # a horizontal edge never crosses the ray
                crosses = ((yi > y) != (yj > y)) & (x < (xj - xi) * (y - yi) / (yj - yi) + xi)
                inside = inside ^ crosses
        out = torch.where(inside, torch.clamp(out, min=zone.intensity), out)
    return out


class ZoneMap:
    """The zones of each batch row's scenario (rows may fly different scenarios).

    Args:
        zones_per_row: One zone sequence per batch row.
    """

    def __init__(self, zones_per_row: Sequence[Sequence[Zone]]) -> None:
        self.zones_per_row = [tuple(z) for z in zones_per_row]

    @classmethod
    def of(cls, scenarios: Sequence[Any]) -> ZoneMap | None:
        """The map of a simulator's per-row scenarios; ``None`` when no row has a zone."""
        zones = [tuple(getattr(s, "zones", ()) or ()) if s is not None else () for s in scenarios]
        return cls(zones) if any(zones) else None

    def intensity(self, position_m: torch.Tensor) -> torch.Tensor:
        """``(B, N)`` zone intensity at true positions ``(B, N, 2)``."""
        if position_m.shape[0] != len(self.zones_per_row):
            raise ValueError(f"positions for {position_m.shape[0]} rows, zones for {len(self.zones_per_row)}")
        groups: dict[tuple[Zone, ...], list[int]] = {}
        for b, zones in enumerate(self.zones_per_row):
            groups.setdefault(zones, []).append(b)
        if len(groups) == 1:
            return zone_intensity(next(iter(groups)), position_m)
        out = position_m.new_zeros(position_m.shape[:-1])
        for zones, rows in groups.items():
            index = torch.as_tensor(rows, device=position_m.device)
            out[index] = zone_intensity(zones, position_m[index])
        return out
