"""Seeded random route networks for training diversity (evaluation uses the fixed default).

:class:`RandomScenarios` draws airspaces in the style of the default one: crossing routes
between points on a circle of radius ``radius_m`` (so each is about ``2 * radius_m`` long),
each with one lateral dog-leg waypoint, plus merging routes that start elsewhere on the
circle and join an earlier route part-way, then follow it to its end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from uas_sep_env.constants import MIN_SPEED_MPS
from uas_sep_env.scenario import Route, Scenario

__all__ = ["RandomScenarios"]


def _uniform(g: torch.Generator, low: float, high: float) -> float:
    return low + (high - low) * float(torch.rand((), generator=g, dtype=torch.float64))


@dataclass(frozen=True)
class RandomScenarios:
    """A :class:`~uas_sep_env.simulator.core.ScenarioSource` of random crossing-and-merging airspaces.

    Args:
        n_flights: Flights per episode, the same for every draw (>= number of routes).
        min_routes, max_routes: Route count range (inclusive).
        merge_probability: Chance that a route after the first merges into an earlier one.
        radius_m: Radius of the circle route ends lie on; crossing routes are ~2x this long.
        max_dogleg_m: Largest lateral offset of a crossing route's middle waypoint.
        spawn_window_range_s: Range the spawn window is drawn from (density control).
        min_spawn_spacing_m: In-trail spacing at spawn, as in :class:`Scenario`.
        time_limit_margin_s: Time limit = spawn window + longest route at minimum speed
            + this margin.
    """

    n_flights: int = 65
    min_routes: int = 4
    max_routes: int = 7
    merge_probability: float = 0.35
    radius_m: float = 5000.0
    max_dogleg_m: float = 1500.0
    spawn_window_range_s: tuple[float, float] = (700.0, 1200.0)
    min_spawn_spacing_m: float = 150.0
    time_limit_margin_s: int = 300

    def __post_init__(self) -> None:
        if not (isinstance(self.min_routes, int) and isinstance(self.max_routes, int)
                and 1 <= self.min_routes <= self.max_routes):
            raise ValueError(f"need 1 <= min_routes <= max_routes, got {self.min_routes}, {self.max_routes}")
        if not isinstance(self.n_flights, int) or self.n_flights < self.max_routes:
            raise ValueError(f"n_flights must be an int >= max_routes={self.max_routes}, got {self.n_flights!r}")
        if not 0.0 <= self.merge_probability <= 1.0:
            raise ValueError(f"merge_probability must be in [0, 1], got {self.merge_probability}")
        if not (math.isfinite(self.radius_m) and self.radius_m >= 1000.0):
            raise ValueError(f"radius_m must be >= 1000, got {self.radius_m}")
        if not (0.0 <= self.max_dogleg_m < self.radius_m):
            raise ValueError(f"max_dogleg_m must be in [0, radius_m), got {self.max_dogleg_m}")
        low, high = self.spawn_window_range_s
        if not 0.0 < low <= high:
            raise ValueError(f"spawn_window_range_s must be 0 < low <= high, got {self.spawn_window_range_s}")
        gap = math.ceil(self.min_spawn_spacing_m / MIN_SPEED_MPS)
        # The busiest route gets ceil(n_flights / n_routes) flights, at most this many:
        if (math.ceil(self.n_flights / self.min_routes) - 1) * gap > low:
            raise ValueError(
                f"spawn_window_range_s low={low} s is too short for {self.n_flights} flights on "
                f"{self.min_routes} routes at {gap} s in-trail spacing"
            )

    @property
    def max_segments(self) -> int:
        """Segments per drawn route: every route has three waypoints (a crossing route's
        dog-leg, or a merging route's approach, join point and host destination)."""
        return 2

    @property
    def max_route_length_m(self) -> float:
        """Upper bound on drawn route lengths (used for observation bounds)."""
        # Crossing route: two legs, each at most radius + dogleg apart -> <= 2 * hypot(2R, d);
        # merging route: an approach chord (<= 2R) plus the tail of a crossing route.
        crossing = 2.0 * math.hypot(self.radius_m * 2.0, self.max_dogleg_m)
        return crossing + 2.0 * self.radius_m

    def _crossing(self, g: torch.Generator, name: str) -> tuple[tuple[float, float], ...]:
        theta = _uniform(g, -math.pi, math.pi)
        end_theta = theta + math.pi + _uniform(g, -0.6, 0.6)
        a = (self.radius_m * math.cos(theta), self.radius_m * math.sin(theta))
        b = (self.radius_m * math.cos(end_theta), self.radius_m * math.sin(end_theta))
        mid = ((a[0] + b[0]) / 2, (a[1] + b[1]) / 2)
        length = math.dist(a, b)
        normal = (-(b[1] - a[1]) / length, (b[0] - a[0]) / length)
        offset = _uniform(g, -self.max_dogleg_m, self.max_dogleg_m)
        dogleg = (mid[0] + offset * normal[0], mid[1] + offset * normal[1])
        return (a, dogleg, b)

    def _merging(self, g: torch.Generator, host: tuple[tuple[float, float], ...]) -> tuple[tuple[float, float], ...]:
        # Join the host on its second leg, between 10% and 50% along it.
        frac = _uniform(g, 0.1, 0.5)
        p, q = host[1], host[2]
        join = (p[0] + frac * (q[0] - p[0]), p[1] + frac * (q[1] - p[1]))
        host_heading = math.atan2(q[1] - p[1], q[0] - p[0])
        # Approach from 30-75 degrees off the host's direction, from behind the join point.
        side = 1.0 if float(torch.rand((), generator=g)) < 0.5 else -1.0
        angle = host_heading + math.pi - side * math.radians(_uniform(g, 30.0, 75.0))
        reach = _uniform(g, 0.5, 0.9) * self.radius_m
        start = (join[0] + reach * math.cos(angle), join[1] + reach * math.sin(angle))
        return (start, join, q)

    def sample(self, generator: torch.Generator) -> Scenario:
        """Draw one scenario from ``generator`` (a CPU ``torch.Generator``)."""
        g = generator
        for _attempt in range(100):
            n_routes = int(torch.randint(self.min_routes, self.max_routes + 1, (), generator=g))
            polylines: list[tuple[tuple[float, float], ...]] = []
            for r in range(n_routes):
                if r > 0 and float(torch.rand((), generator=g)) < self.merge_probability:
                    host = polylines[int(torch.randint(0, r, (), generator=g))]
                    polylines.append(self._merging(g, host if len(host) == 3 else host[-3:]))
                else:
                    polylines.append(self._crossing(g, f"route-{r}"))
            counts = [self.n_flights // n_routes] * n_routes
            for i in torch.randperm(n_routes, generator=g)[: self.n_flights % n_routes].tolist():
                counts[i] += 1
            window = _uniform(g, *self.spawn_window_range_s)
            spacing_ok = all(
                math.dist(a[0], b[0]) > 2 * self.min_spawn_spacing_m
                for i, a in enumerate(polylines) for b in polylines[i + 1:]
            )
            if not spacing_ok:
                continue
            pairs = enumerate(zip(polylines, counts, strict=True))
            routes = tuple(Route(f"route-{i}", pts, c) for i, (pts, c) in pairs)
            longest = max(r.length_m for r in routes)
            time_limit = int(math.ceil(window + longest / MIN_SPEED_MPS)) + self.time_limit_margin_s
            return Scenario(name="random", routes=routes, spawn_window_s=window,
                            min_spawn_spacing_m=self.min_spawn_spacing_m, time_limit_s=time_limit)
        raise RuntimeError("could not draw a scenario with well-separated route origins in 100 tries")
