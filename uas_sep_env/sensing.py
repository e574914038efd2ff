"""Pairwise traffic geometry and Remote ID sensing of the K nearest intruders."""

from __future__ import annotations

import torch

from uas_sep_env.layout import ObservationLayout

__all__ = ["PairGeometry", "pair_geometry", "nearest_intruders", "build_observation"]


class PairGeometry:
    """Pairwise geometry of one batch of airspaces.

    Attributes:
        relative_m: ``(B, N, N, 2)``; ``[b, i, j]`` is aircraft j's position minus aircraft i's.
        separation_m: ``(B, N, N)`` distances between active pairs, ``inf`` elsewhere
            (including the diagonal and any pair with an inactive aircraft).
    """

    __slots__ = ("relative_m", "separation_m")

    def __init__(self, relative_m: torch.Tensor, separation_m: torch.Tensor) -> None:
        self.relative_m = relative_m
        self.separation_m = separation_m


def pair_geometry(position_m: torch.Tensor, active: torch.Tensor) -> PairGeometry:
    """Relative positions and active-pair separations.

    Args:
        position_m: ``(B, N, 2)`` east/north positions.
        active: ``(B, N)`` bool, aircraft in the air.
    """
    relative = position_m.unsqueeze(1) - position_m.unsqueeze(2)
    distance = torch.linalg.vector_norm(relative, dim=-1)
    n = position_m.shape[1]
    pair_active = active.unsqueeze(1) & active.unsqueeze(2)
    pair_active &= ~torch.eye(n, dtype=torch.bool, device=position_m.device)
    separation = distance.masked_fill(~pair_active, float("inf"))
    return PairGeometry(relative, separation)


def nearest_intruders(separation_m: torch.Tensor, k: int,
                      sensing_range_m: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The ``k`` nearest intruders of each aircraft, nearest first.

    Returns:
        ``(index (B, N, k) long, distance (B, N, k), valid (B, N, k) bool)``; a slot is valid
        when an active intruder lies strictly within ``sensing_range_m``. When fewer than
        ``k`` other aircraft exist, the extra slots are invalid (index 0).
    """
    b, n, _ = separation_m.shape
    kk = min(k, n)
    distance, index = torch.topk(separation_m, kk, dim=-1, largest=False, sorted=True)
    if kk < k:
        pad = k - kk
        distance = torch.cat([distance, distance.new_full((b, n, pad), float("inf"))], -1)
        index = torch.cat([index, index.new_zeros((b, n, pad))], -1)
    valid = distance < sensing_range_m
    return index, distance, valid


def build_observation(layout: ObservationLayout, relative_m: torch.Tensor,
                      speed_mps: torch.Tensor, heading_rad: torch.Tensor,
                      distance_to_goal_m: torch.Tensor, previous_action: torch.Tensor,
                      active: torch.Tensor, intruder_index: torch.Tensor,
                      intruder_valid: torch.Tensor) -> torch.Tensor:
    """Per-aircraft observation rows in the layout of :class:`ObservationLayout`.

    Args:
        relative_m: ``(B, N, N, 2)`` pairwise relative positions.
        speed_mps, heading_rad, distance_to_goal_m, previous_action: ``(B, N)`` own states.
        active: ``(B, N)`` bool; inactive rows are zeros.
        intruder_index, intruder_valid: ``(B, N, K)`` from :func:`nearest_intruders`.

    Returns:
        ``(B, N, layout.size)`` tensor.
    """
    b, n, k = intruder_index.shape
    rel = torch.gather(relative_m, 2, intruder_index.unsqueeze(-1).expand(b, n, k, 2))
    kinematics = torch.stack([speed_mps, heading_rad], dim=-1)  # (B, N, 2)
    flat = intruder_index.reshape(b, n * k, 1).expand(b, n * k, 2)
    intruder_kin = torch.gather(kinematics, 1, flat).reshape(b, n, k, 2)
    valid = intruder_valid.unsqueeze(-1).to(rel.dtype)
    intruders = torch.cat([rel, intruder_kin, valid.new_ones(b, n, k, 1)], dim=-1) * valid
    own = torch.stack([speed_mps, heading_rad, distance_to_goal_m, previous_action], dim=-1)
    own = own * active.unsqueeze(-1).to(own.dtype)
    return torch.cat([own, intruders.reshape(b, n, k * layout.intruder_size)], dim=-1)
