"""Pairwise traffic geometry and Remote ID sensing of the K nearest intruders.

Pairwise distances are computed on a *compacted* view of each row: the ``M`` = (most
aircraft flying in any row) active aircraft are gathered first, so pairwise work scales with
aircraft in the air, not with the episode's flight slots. Inactive compact entries are
parked at far-away, mutually distant sentinel positions, so every distance test excludes
them without a mask. The in-range pairs are then extracted as a sparse list, ranked per
owner; the K nearest of each owner fill the intruder slots of its observation row.
"""

from __future__ import annotations

import functools

import torch

from uas_sep_env.layout import ObservationLayout

__all__ = ["TrafficPicture", "InRangePairs", "traffic_picture", "in_range_pairs",
           "kept_pairs", "intruder_tables", "build_observation", "FAR_M"]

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
    # In place: each fresh (B, M, M) buffer costs a first touch of its pages.
    separation_sq = rel_east.mul_(rel_east).addcmul_(rel_north, rel_north).add_(diagonal)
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
    # Flat indices into the (B, M, M) picture are cheaper to extract and index than
    # (row, own, intruder) triples; flat // M is the owner row * M + own directly.
    flat_sq = picture.separation_sq_m2.reshape(-1)
    flat = torch.nonzero(flat_sq < range_sq).squeeze(-1)
    sq = flat_sq[flat]
    owner = torch.div(flat, m, rounding_mode="floor")
    # nonzero yields (row, own)-major order; sort by separation within each owner with one
    # sort on owner + sq / range^2 (the fraction is < 1, so owners never mix).
    key = torch.add(owner.to(torch.float64), sq.to(torch.float64), alpha=1.0 / (range_sq * (1.0 + 1e-9)))
    perm = torch.sort(key, stable=True).indices
    flat, sq, owner = flat[perm], sq[perm], owner[perm]
    row = torch.div(owner, m, rounding_mode="floor")
    counts = torch.bincount(owner, minlength=b * m)
    first = torch.cumsum(counts, 0) - counts
    rank = torch.arange(owner.numel(), device=owner.device) - first[owner]
    order = picture.order.reshape(-1)  # compact entry -> flight slot, flat over (row, entry)
    intruder = row * m + (flat - owner * m)
    return InRangePairs(row, order[owner], order[intruder], sq, rank)


def kept_pairs(pairs: InRangePairs, k: int) -> InRangePairs:
    """The pairs an observation holds: each owner's ``k`` nearest (``rank < k``), in the
    same ``(row, own, rank)`` order."""
    kept = torch.nonzero(pairs.rank < k).squeeze(-1)  # once, not once per boolean-mask index
    return InRangePairs(pairs.row[kept], pairs.own_slot[kept], pairs.intruder_slot[kept],
                        pairs.separation_sq_m2[kept], pairs.rank[kept])


def intruder_tables(kept: InRangePairs, batch: int, n_slots: int,
                    k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Which aircraft fills each intruder slot, and each slot's nearest separation.

    Args:
        kept: The pairs of :func:`kept_pairs`.

    Returns:
        ``(intruder_ids (B, N, k) long, nearest_m (B, N))``: the flight slot in each
        intruder slot (``-1`` where empty) and the distance to the nearest in-range intruder
        (``inf`` where none).
    """
    device = kept.row.device
    ids = torch.full((batch, n_slots, k), -1, dtype=torch.long, device=device)
    ids.index_put_((kept.row, kept.own_slot, kept.rank), kept.intruder_slot)
    nearest = torch.full((batch, n_slots), float("inf"), dtype=kept.separation_sq_m2.dtype, device=device)
    first = torch.nonzero(kept.rank == 0).squeeze(-1)  # once, not once per boolean-mask index
    nearest.index_put_((kept.row[first], kept.own_slot[first]), kept.separation_sq_m2[first].sqrt())
    return ids, nearest


def build_observation(layout: ObservationLayout, kinematics: torch.Tensor, own: torch.Tensor,
                      active: torch.Tensor, kept: InRangePairs) -> torch.Tensor:
    """Observation rows in the layout of :class:`ObservationLayout`.

    Only the slots that hold an intruder are computed (about one in ten at the default
    density): their ``(Q, 5)`` features are scattered into zeroed rows, so the cost scales
    with the pairs in view rather than with ``B x N x K``.

    Args:
        kinematics: ``(B, N, 4)`` east (m), north (m), speed (m/s), heading (rad) per slot.
        own: ``(B, N, 4)`` own block (speed, heading, distance to goal, previous action).
        active: ``(B, N)`` bool; rows of aircraft not flying are zeros.
        kept: The pairs of :func:`kept_pairs` (each owner's ``K`` nearest in range).

    Returns:
        ``(B, N, layout.size)``; rows of inactive aircraft and empty slots are zeros.
    """
    b, n, _ = kinematics.shape
    intruder = kinematics[kept.row, kept.intruder_slot]  # (Q, 4)
    rel = intruder[:, :2] - kinematics[kept.row, kept.own_slot, :2]
    features = torch.cat([rel, intruder[:, 2:], torch.ones_like(rel[:, :1])], dim=-1)  # (Q, 5)
    # One spare element after the rows lets a stage that owns this tensor write into it in
    # place (uas_sep_env.filters.pairs.has_spare).
    numel = b * n * layout.size
    out = own.new_zeros(numel + 1)[:numel].view(b, n, layout.size)
    torch.mul(own, active.unsqueeze(-1).to(own.dtype), out=out[..., :layout.own_size])
    slots = out[..., layout.own_size:].unflatten(-1, (layout.num_intruders, layout.intruder_size))
    slots.index_put_((kept.row, kept.own_slot, kept.rank), features)
    return out
