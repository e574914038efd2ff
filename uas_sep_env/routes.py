"""Route geometry as batched tensors, and position/heading lookup along a route.

Turn model: aircraft follow the route polyline exactly; heading is the direction of the
segment the aircraft is on and changes instantaneously at a waypoint (sUAS turn radii at
20 m/s are tens of metres, small against 100 m separation and km-long segments).
"""

from __future__ import annotations

import math

import torch

from uas_sep_env.scenario import Scenario

__all__ = ["SEGMENT_COLUMNS", "FlightRoutes", "flight_routes", "position_and_heading"]

SEGMENT_COLUMNS = ("start_east", "start_north", "dir_east", "dir_north", "start_along", "heading")
"""Columns of a segment-table row: start point (m), unit direction, arc length at the start
of the segment (m), heading (rad)."""

_PAD_ALONG_M = 1.0e9  # end-of-segment arc length for padding segments: never selected


class FlightRoutes:
    """Per-flight-slot route tables for one scenario.

    Attributes:
        segments: ``(n_flights, n_segments, 6)`` rows as in :data:`SEGMENT_COLUMNS`.
        segment_end_m: ``(n_flights, n_segments)`` arc length at each segment's end; padding
            segments are ``1e9`` so a lookup never selects them.
        length_m: ``(n_flights,)`` route length of each slot.
        route_index: ``(n_flights,)`` index of the slot's route in ``scenario.routes``.
    """

    def __init__(self, segments: torch.Tensor, segment_end_m: torch.Tensor,
                 length_m: torch.Tensor, route_index: torch.Tensor) -> None:
        self.segments = segments
        self.segment_end_m = segment_end_m
        self.length_m = length_m
        self.route_index = route_index


def flight_routes(scenario: Scenario, n_segments: int | None = None,
                  dtype: torch.dtype = torch.float32) -> FlightRoutes:
    """Build the route tables of every flight slot; slots are grouped by route, in route order.

    Args:
        scenario: The scenario.
        n_segments: Pad to this many segments (at least the scenario's most).
    """
    needed = scenario.max_waypoints - 1
    n_segments = needed if n_segments is None else n_segments
    if n_segments < needed:
        raise ValueError(f"n_segments must be >= {needed} for this scenario, got {n_segments}")
    route_rows = []
    route_ends = []
    for route in scenario.routes:
        rows, ends, along = [], [], 0.0
        for (e0, n0), (e1, n1) in zip(route.waypoints[:-1], route.waypoints[1:], strict=True):
            seg = math.hypot(e1 - e0, n1 - n0)
            de, dn = (e1 - e0) / seg, (n1 - n0) / seg
            rows.append([e0, n0, de, dn, along, math.atan2(dn, de)])
            along += seg
            ends.append(along)
        while len(rows) < n_segments:
            rows.append(list(rows[-1]))
            ends.append(_PAD_ALONG_M)
        route_rows.append(rows)
        route_ends.append(ends)
    per_route = torch.tensor(route_rows, dtype=torch.float64)
    per_route_end = torch.tensor(route_ends, dtype=torch.float64)
    lengths = torch.tensor([r.length_m for r in scenario.routes], dtype=torch.float64)
    counts = torch.tensor([r.flights for r in scenario.routes])
    route_index = torch.repeat_interleave(torch.arange(len(scenario.routes)), counts)
    return FlightRoutes(
        segments=per_route[route_index].to(dtype),
        segment_end_m=per_route_end[route_index].to(dtype),
        length_m=lengths[route_index].to(dtype),
        route_index=route_index,
    )


def position_and_heading(segments: torch.Tensor, segment_end_m: torch.Tensor,
                         along_m: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Position and heading of aircraft ``along_m`` metres along their routes.

    Args:
        segments: ``(..., n_segments, 6)`` segment tables.
        segment_end_m: ``(..., n_segments)`` segment end arc lengths.
        along_m: ``(...)`` arc length flown, clamped by the caller to ``[0, length]``.

    Returns:
        ``(position (..., 2) east/north m, heading (...) rad)``.
    """
    seg = torch.searchsorted(segment_end_m, along_m.unsqueeze(-1))
    seg = seg.clamp_(max=segments.shape[-2] - 1)
    row = torch.gather(segments, -2, seg.unsqueeze(-1).expand(*seg.shape, segments.shape[-1]))
    row = row.squeeze(-2)
    offset = (along_m - row[..., 4]).unsqueeze(-1)
    position = row[..., 0:2] + offset * row[..., 2:4]
    return position, row[..., 5]
