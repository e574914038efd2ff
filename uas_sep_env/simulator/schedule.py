"""Seeded spawn schedules with a guaranteed minimum in-trail spacing."""

from __future__ import annotations

import torch

__all__ = ["sample_spawn_times"]


def sample_spawn_times(route_index: torch.Tensor, spawn_window_s: float, spawn_gap_s: int,
                       generator: torch.Generator) -> torch.Tensor:
    """Spawn times of every flight slot, whole seconds, earliest flight at 0.

    Within a route, successive spawns are at least ``spawn_gap_s`` apart: times are drawn
    as ``floor(u_(k) * (W - (n - 1) g)) + k g`` with ``u_(k)`` the sorted uniforms of the
    route's ``n`` flights (exactly uniform over admissible schedules, no rejection).

    Args:
        route_index: ``(n_flights,)`` route of each slot, grouped (non-decreasing).
        spawn_window_s: W, the window spawns fall in.
        spawn_gap_s: g, minimum seconds between spawns on one route.
        generator: The CPU generator that owns this draw.

    Returns:
        ``(n_flights,)`` float64 tensor on CPU, matching each slot's position in its route's
        spawn order (slot order within a route is spawn order).
    """
    n = route_index.shape[0]
    u = torch.rand(n, generator=generator, dtype=torch.float64)
    # Sort within each route: route blocks are contiguous, so a key of route + u sorts
    # every block independently and keeps the blocks in place.
    u_sorted = torch.sort(route_index.to(torch.float64) * 2.0 + u).values - route_index * 2.0
    counts = torch.bincount(route_index)
    starts = torch.cumsum(counts, 0) - counts
    rank = torch.arange(n) - starts[route_index]
    slack = spawn_window_s - (counts[route_index] - 1) * spawn_gap_s
    times = torch.floor(u_sorted * slack) + rank * spawn_gap_s
    return times - times.min()
