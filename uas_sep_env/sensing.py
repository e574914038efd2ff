"""Pairwise traffic geometry and Remote ID sensing of the K nearest intruders.

Pairwise distances are computed on a *compacted* view of each row: the ``M`` = (most
aircraft flying in any row) active aircraft are gathered first, so pairwise work scales with
aircraft in the air, not with the episode's flight slots. Inactive compact entries are
parked at far-away, mutually distant sentinel positions, so every distance test excludes
them without a mask. The in-range pairs are then extracted as a sparse list, ranked per
owner, and written into per-slot nearest-intruder tables from which observations are built.
"""

from __future__ import annotations

import functools

import torch

from uas_sep_env.layout import ObservationLayout

__all__ = ["TrafficPicture", "InRangePairs", "traffic_picture", "in_range_pairs",
           "nearest_intruders", "build_observation", "FAR_M"]

FAR_M = 1.0e7
"""Parking distance (m) of inactive aircraft in the compact picture; anything this far is
out of every sensing range."""

_FAR_SPACING_M = 1.0e4  # spacing between parked aircraft: more than any sensing range


class TrafficPicture:
    """Compacted pairwise geometry of a batch of airspaces.

    Attributes:
        order: ``(B, M)`` slot index of each compact entry (active slots first).
        active: ``(B, M)`` bool, the compact entry is a flying aircraft.
        separation_sq_m2: ``(B, M, M)`` squared distances; ``inf`` on the diagonal and at
            least ``FAR_M**2`` for any pair with an inactive entry.
    """

    __slots__ = ("order", "active", "separation_sq_m2")

    def __init__(self, order: torch.Tensor, active: torch.Tensor, separation_sq_m2: torch.Tensor) -> None:
        self.order = order
        self.active = active
        self.separation_sq_m2 = separation_sq_m2


@functools.lru_cache(maxsize=64)
def _constants(m: int, device: torch.device, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    """Parked positions ``(m, 2)`` (far away, mutually far apart) and an ``(m, m)`` matrix
    that is ``inf`` on the diagonal and 0 elsewhere. Read-only, shared between calls."""
    far = FAR_M + _FAR_SPACING_M * torch.arange(m, device=device, dtype=dtype)
    parked = torch.stack([far, far], dim=-1)
    diagonal = torch.diag(torch.full((m,), float("inf"), device=device, dtype=dtype))
    return parked, diagonal


def traffic_picture(position_m: torch.Tensor, active: torch.Tensor) -> TrafficPicture:
    """Compact pairwise geometry of the flying aircraft.

    Args:
        position_m: ``(B, N, 2)`` east/north positions.
        active: ``(B, N)`` bool, aircraft flying.
    """
    m = max(int(active.sum(-1).max()), 1)
    # Stable sort puts active slots first, in slot order.
    order = torch.argsort(active.logical_not().to(torch.uint8), dim=-1, stable=True)[:, :m]
    c_active = torch.gather(active, 1, order)
    parked, diagonal = _constants(m, position_m.device, position_m.dtype)
    xy = torch.gather(position_m, 1, order.unsqueeze(-1).expand(-1, -1, 2))
    xy = torch.where(c_active.unsqueeze(-1), xy, parked)
    east, north = xy[..., 0], xy[..., 1]
    rel_east = east.unsqueeze(1) - east.unsqueeze(2)
    rel_north = north.unsqueeze(1) - north.unsqueeze(2)
    separation_sq = torch.addcmul(rel_east * rel_east, rel_north, rel_north).add_(diagonal)
    return TrafficPicture(order, c_active, separation_sq)


class InRangePairs:
    """The sparse list of ordered compact pairs ``(i, j)`` closer than the sensing range.

    Attributes:
        row: ``(Q,)`` long batch row of the picture.
        own_slot, intruder_slot: ``(Q,)`` long flight-slot indices of the pair, sorted by
            ``(row, own)`` and, within one owner, by separation (nearest first).
        separation_sq_m2: ``(Q,)`` squared separations.
        rank: ``(Q,)`` long position of the intruder in its owner's nearest-first list.
    """

    __slots__ = ("row", "own_slot", "intruder_slot", "separation_sq_m2", "rank")

    def __init__(self, row: torch.Tensor, own_slot: torch.Tensor, intruder_slot: torch.Tensor,
                 separation_sq_m2: torch.Tensor, rank: torch.Tensor) -> None:
        self.row = row
        self.own_slot = own_slot
        self.intruder_slot = intruder_slot
        self.separation_sq_m2 = separation_sq_m2
        self.rank = rank


def in_range_pairs(picture: TrafficPicture, range_m: float) -> InRangePairs:
    """Extract and rank the pairs of ``picture`` strictly within ``range_m``."""
    b, m, _ = picture.separation_sq_m2.shape
    range_sq = range_m * range_m
    where = torch.nonzero(picture.separation_sq_m2 < range_sq)  # (Q, 3): row, own, intruder
    row, own, intruder = where.unbind(-1)
    sq = picture.separation_sq_m2[row, own, intruder]
    # nonzero yields (row, own)-major order; sort by separation within each owner with one
    # sort on owner + sq / range^2 (the fraction is < 1, so owners never mix).
    owner = row * m + own
    key = torch.add(owner.to(torch.float64), sq.to(torch.float64), alpha=1.0 / (range_sq * (1.0 + 1e-9)))
    perm = torch.sort(key, stable=True).indices
    row, own, intruder = where[perm].unbind(-1)
    sq, owner = sq[perm], owner[perm]
    counts = torch.bincount(owner, minlength=b * m)
    first = torch.cumsum(counts, 0) - counts
    rank = torch.arange(owner.numel(), device=owner.device) - first[owner]
    return InRangePairs(row, picture.order[row, own], picture.order[row, intruder], sq, rank)


def nearest_intruders(pairs: InRangePairs, batch: int, n_slots: int,
                      k: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The ``k`` nearest in-range intruders of each flight slot, nearest first.

    Returns:
        ``(index (B, N, k) long, distance_m (B, N, k), valid (B, N, k) bool)``: intruder
        slot indices (0 in empty slots), distances (``inf`` in empty slots) and whether the
        slot holds an intruder strictly within the sensing range.
    """
    # Pairs ranked k or worse land in a spare (k+1)-th slot that is sliced off, which is
    # cheaper than boolean-mask selection.
    rank = pairs.rank.clamp(max=k)
    device = pairs.row.device
    dtype = pairs.separation_sq_m2.dtype
    index = torch.zeros(batch, n_slots, k + 1, dtype=torch.long, device=device)
    distance = torch.full((batch, n_slots, k + 1), float("inf"), dtype=dtype, device=device)
    valid = torch.zeros(batch, n_slots, k + 1, dtype=torch.bool, device=device)
    where = (pairs.row, pairs.own_slot, rank)
    index.index_put_(where, pairs.intruder_slot)
    distance.index_put_(where, pairs.separation_sq_m2.sqrt())
    valid.index_put_(where, torch.ones_like(rank, dtype=torch.bool))
    return index[..., :k], distance[..., :k], valid[..., :k]


def build_observation(layout: ObservationLayout, kinematics: torch.Tensor, own: torch.Tensor,
                      active: torch.Tensor, intruder_index: torch.Tensor,
                      intruder_valid: torch.Tensor) -> torch.Tensor:
    """Observation rows in the layout of :class:`ObservationLayout`.

    Args:
        kinematics: ``(B, N, 4)`` east (m), north (m), speed (m/s), heading (rad) per slot.
        own: ``(B, N, 4)`` own block (speed, heading, distance to goal, previous action).
        active: ``(B, N)`` bool; rows of aircraft not flying are zeros.
        intruder_index, intruder_valid: ``(B, N, K)`` from :func:`nearest_intruders`.

    Returns:
        ``(B, N, layout.size)``; rows of inactive aircraft and invalid slots are zeros.
    """
    b, n, k = intruder_index.shape
    flat = intruder_index.reshape(b, n * k, 1).expand(b, n * k, 4)
    intruder = torch.gather(kinematics, 1, flat).reshape(b, n, k, 4)
    rel = intruder[..., :2] - kinematics[..., :2].unsqueeze(2)
    valid = intruder_valid.to(own.dtype).unsqueeze(-1)
    intruders = torch.cat([rel, intruder[..., 2:], valid], dim=-1) * valid
    own = own * active.unsqueeze(-1).to(own.dtype)
    # One spare element after the rows lets a stage that owns this tensor write into it in
    # place (uas_sep_env.filters.pairs.has_spare).
    numel = b * n * layout.size
    out = own.new_empty(numel + 1)[:numel].view(b, n, layout.size)
    return torch.cat([own, intruders.reshape(b, n, k * layout.intruder_size)], dim=-1, out=out)
