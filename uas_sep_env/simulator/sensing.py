"""Pairwise traffic geometry and Remote ID sensing of the K nearest intruders.

Pairwise distances are computed on a *compacted* view of each row: the ``M`` = (most
aircraft flying in any row) active aircraft are gathered first, so pairwise work scales with
aircraft in the air, not with the episode's flight slots. Inactive compact entries are
parked at far-away, mutually distant sentinel positions, so every distance test excludes
them without a mask. The in-range pairs are then extracted as a sparse list, ranked per
owner; the K nearest of each owner fill the intruder slots of its observation row.

These torch functions are the reference and run on every device. On the CPU, :func:`sense`
normally runs the same pass fused into one numba kernel (:mod:`uas_sep_env.simulator.sensing_kernel`)
whose outputs are equal bit for bit: squared separations are two rounded squares and a rounded
sum in both (no fused multiply-add), ranks sort by separation with ties in slot order, and the
one square root (nearest separation) is torch's in both.
"""

from __future__ import annotations

import functools
from typing import Literal, NamedTuple

import numpy as np
import torch

from uas_sep_env.layout import ObservationLayout
from uas_sep_env.simulator import sensing_kernel
from uas_sep_env.simulator.aircraft_kernel import AircraftErrors
from uas_sep_env.simulator.buffers import RecycledBuffers
from uas_sep_env.simulator.host_state import tensor_of
from uas_sep_env.simulator.sensing_kernel import KernelFilters, KernelThreat

__all__ = ["TrafficPicture", "InRangePairs", "SensedTraffic", "sense", "traffic_picture",
           "in_range_pairs", "kept_pairs", "intruder_tables", "build_observation", "FAR_M",
           "KERNELS", "resolve_kernel", "sense_arrays", "HostSensing"]

KERNELS = ("auto", "torch", "fused")
"""Implementations of the simulator step (``BatchedAirspace(kernel=...)``) and of :func:`sense`:
``"torch"`` (the reference operators, any device), ``"fused"`` (the numba CPU kernels, equal
outputs) and ``"auto"`` (fused on CPU where numba is installed, else torch)."""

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
    # In place: each fresh (B, M, M) buffer costs a first touch of its pages. Two rounded
    # squares and a rounded sum (no fused multiply-add, which addcmul uses on some CPUs), so
    # every backend and the fused CPU kernel round alike.
    separation_sq = rel_east.mul_(rel_east).add_(rel_north.mul_(rel_north)).add_(diagonal)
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


def _owner_then_separation(owner: torch.Tensor, sq: torch.Tensor) -> torch.Tensor:
    """The permutation that sorts pairs by owner, then separation, ties in their given order.

    For 32-bit (and narrower) floats one stable sort on ``owner * 2**31 + bits(sq)``: the bit
    pattern of a non-negative float orders like the float and stays below ``2**31``, so the
    key is exact. Wider floats take two stable sorts.
    """
    if sq.element_size() <= 4:
        bits = {4: torch.int32, 2: torch.int16}[sq.element_size()]
        key = owner * 2**31 + sq.view(bits).to(torch.int64)
        return torch.sort(key, stable=True).indices
    by_separation = torch.sort(sq, stable=True).indices
    return by_separation[torch.sort(owner[by_separation], stable=True).indices]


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
    # nonzero yields (row, own)-major order; sort by separation within each owner (ties
    # keep intruder order).
    perm = _owner_then_separation(owner, sq)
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
    nearest_sq = torch.full((batch, n_slots), float("inf"), dtype=kept.separation_sq_m2.dtype, device=device)
    first = torch.nonzero(kept.rank == 0).squeeze(-1)  # once, not once per boolean-mask index
    nearest_sq.index_put_((kept.row[first], kept.own_slot[first]), kept.separation_sq_m2[first])
    # The square root over the whole (B, N) table, as the fused kernel's caller takes it:
    # torch's CPU sqrt is not always correctly rounded, so both paths take the same one.
    nearest = nearest_sq.sqrt_()
    return ids, nearest


def build_observation(layout: ObservationLayout, kinematics: torch.Tensor, own: torch.Tensor,
                      active: torch.Tensor, kept: InRangePairs,
                      buffers: RecycledBuffers | None = None) -> torch.Tensor:
    """Observation rows in the layout of :class:`ObservationLayout`.

    Only the slots that hold an intruder are computed (about one in ten at the default
    density): their ``(Q, 5)`` features are scattered into zeroed rows, so the cost scales
    with the pairs in view rather than with ``B x N x K``.

    Args:
        kinematics: ``(B, N, 4)`` east (m), north (m), speed (m/s), heading (rad) per slot.
        own: ``(B, N, 4)`` own block (speed, heading, distance to goal, previous action).
        active: ``(B, N)`` bool; rows of aircraft not flying are zeros.
        kept: The pairs of :func:`kept_pairs` (each owner's ``K`` nearest in range).
        buffers: Where to take the zeroed output storage from (default: a new tensor).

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
    out = _zeros(numel + 1, own, buffers)[:numel].view(b, n, layout.size)
    torch.mul(own, active.unsqueeze(-1).to(own.dtype), out=out[..., :layout.own_size])
    slots = out[..., layout.own_size:].unflatten(-1, (layout.num_intruders, layout.intruder_size))
    slots.index_put_((kept.row, kept.own_slot, kept.rank), features)
    return out


class SensedTraffic(NamedTuple):
    """What one sensing pass over ``R`` airspace rows produced.

    Attributes:
        pairs: Every in-range ordered pair (:func:`in_range_pairs`), for the safety truth.
        observation: ``(R, N, layout.size)`` observation rows (one spare storage element
            after them, as :func:`build_observation` leaves).
        nearest_m: ``(R, N)`` distance to the nearest in-range intruder (``inf`` if none).
        intruder_ids: ``(R, N, K)`` long flight slot in each intruder slot, ``-1`` if empty.
        kept_row, kept_own_slot, kept_rank: ``(Q_k,)`` long, the filled intruder slots
            (row, owner slot, rank), sorted by ``(row, owner, rank)``.
        assessed: With sensing filters, the action filters' ``(slack (S, R N, 3), least
            barrier (S, R N))`` (:func:`uas_sep_env.simulator.sensing_kernel.sense_rows`); else ``None``.
    """

    pairs: InRangePairs
    observation: torch.Tensor
    nearest_m: torch.Tensor
    intruder_ids: torch.Tensor
    kept_row: torch.Tensor
    kept_own_slot: torch.Tensor
    kept_rank: torch.Tensor
    assessed: tuple[torch.Tensor, torch.Tensor] | None = None


def resolve_kernel(kernel: str, device: torch.device) -> Literal["torch", "fused"]:
    """The implementation :func:`sense` runs for ``kernel`` (one of :data:`KERNELS`)
    on ``device``.

    Raises:
        ValueError: an unknown kernel, or ``"fused"`` off the CPU or without numba.
    """
    if kernel not in KERNELS:
        raise ValueError(f"kernel must be one of {KERNELS}, got {kernel!r}")
    fused_ok = device.type == "cpu" and sensing_kernel.AVAILABLE
    if kernel == "fused" and not fused_ok:
        why = "numba is not installed" if device.type == "cpu" else f"it runs on the CPU, not {device}"
        raise ValueError(f"kernel='fused' is not available here: {why}")
    if kernel == "auto":
        return "fused" if fused_ok else "torch"
    return kernel  # type: ignore[return-value]


_NO_IDS = np.zeros((0, 0, 0), dtype=np.int64)  # asks the kernel to allocate the id table


def _zeros(numel: int, like: torch.Tensor, buffers: RecycledBuffers | None) -> torch.Tensor:
    if buffers is None or not buffers.recycles(numel, like.dtype):
        return like.new_zeros(numel)  # small: no pool bookkeeping
    return buffers.zeros(numel, like.dtype, like.device)


def sense(layout: ObservationLayout, position_m: torch.Tensor, active: torch.Tensor,
          own: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor],
          kernel: Literal["torch", "fused"] = "torch", buffers: RecycledBuffers | None = None,
          threat: KernelThreat | None = None, filters: KernelFilters | None = None,
          aircraft: AircraftErrors | None = None) -> SensedTraffic:
    """Remote ID sensing of ``R`` airspace rows: pairs in range, intruder slots, observations.

    Args:
        layout: Observation layout (its sensing range and ``K``).
        position_m: ``(R, N, 2)`` east/north positions (m).
        active: ``(R, N)`` bool, aircraft flying.
        own: ``(R, N)`` speed (m/s), heading (rad), distance to goal (m) and previous
            speed change (m/s) of every slot, in ``position_m``'s dtype.
        kernel: ``"torch"`` or ``"fused"`` (see :func:`resolve_kernel`); equal outputs.
        buffers: Where the large per-step outputs' storage comes from (the simulator
            recycles unreferenced ones, :class:`~uas_sep_env.simulator.buffers.RecycledBuffers`);
            default new tensors.
        threat: A :class:`~uas_sep_env.simulator.sensing_threat.SensingThreat` for these rows as
            :func:`uas_sep_env.simulator.sensing_kernel.sense_rows` takes it: the observation rows are
            written degraded (fused kernel only).
        filters: Safety filters applied after ``threat`` (fused kernel only; see
            :func:`uas_sep_env.simulator.sensing_kernel.sense_rows`).
        aircraft: Per-aircraft errors the rows are written under (fused kernel only; see
            :func:`uas_sep_env.simulator.sensing_kernel.sense_rows`).
    """
    k = layout.num_intruders
    range_m = float(layout.sensing_range_m)
    if kernel == "fused":
        return _sense_fused(layout, position_m, active, own, buffers, threat, filters, aircraft)
    if threat is not None or filters is not None or aircraft is not None:
        raise ValueError("a sensing threat or filter needs the fused kernel (kernel='fused')")
    picture = traffic_picture(position_m, active)
    pairs = in_range_pairs(picture, range_m)
    kept = kept_pairs(pairs, k)
    ids, nearest = intruder_tables(kept, active.shape[0], active.shape[1], k)
    speed, heading = own[0], own[1]
    kinematics = torch.stack([position_m[..., 0], position_m[..., 1], speed, heading], dim=-1)
    observation = build_observation(layout, kinematics, torch.stack(own, dim=-1), active, kept, buffers)
    return SensedTraffic(pairs, observation, nearest, ids, kept.row, kept.own_slot, kept.rank)


class HostSensing(NamedTuple):
    """A fused sensing pass (:func:`sense_arrays`) as the kernel left it: NumPy arrays, except
    the nearest separations (a tensor: torch takes their square root) and outputs that came
    from recycled tensor storage. The simulator's fused step hands them on unconverted.

    Attributes:
        observation: ``(R, N, F)`` rows, with a spare element after them in their storage
            (a 1-D base one element longer for an array, :func:`~uas_sep_env.simulator.host_state.tensor_of`).
        nearest_m, intruder_ids: as in :class:`SensedTraffic`.
        pairs: ``(row, own_slot, intruder_slot, separation_sq_m2, rank)`` ``(Q,)`` arrays, the
            fields of :class:`InRangePairs`.
        kept: ``(row, own_slot, rank, row * N + own_slot)`` ``(Q_k,)`` int64 arrays of the
            filled intruder slots.
        assessed: With ``filters``, as in :class:`SensedTraffic`.
    """

    observation: torch.Tensor | np.ndarray
    nearest_m: torch.Tensor
    intruder_ids: torch.Tensor | np.ndarray
    pairs: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    kept: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    assessed: tuple[torch.Tensor, torch.Tensor] | None = None


def _sense_fused(layout: ObservationLayout, position_m: torch.Tensor, active: torch.Tensor,
                 own: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor],
                 buffers: RecycledBuffers | None,
                 threat: KernelThreat | None, filters: KernelFilters | None,
                 aircraft: AircraftErrors | None = None) -> SensedTraffic:
    arrays = [(x if x.is_contiguous() else x.contiguous()).numpy() for x in (position_m, active, *own)]
    host = sense_arrays(layout, *arrays, buffers, threat, filters=filters, aircraft=aircraft)
    pairs = InRangePairs(*(torch.from_numpy(x) for x in host.pairs))
    observation, ids = (x if isinstance(x, torch.Tensor) else tensor_of(x)
                        for x in (host.observation, host.intruder_ids))
    return SensedTraffic(pairs, observation, host.nearest_m, ids, *(torch.from_numpy(x) for x in host.kept[:3]),
                         host.assessed)


_TORCH_DTYPES = {np.dtype(np.float32): torch.float32, np.dtype(np.float64): torch.float64}


def sense_arrays(layout: ObservationLayout, position_m: np.ndarray, active: np.ndarray, speed: np.ndarray,
                 heading: np.ndarray, to_goal: np.ndarray, previous_action: np.ndarray,
                 buffers: RecycledBuffers | None = None,
                 threat: KernelThreat | None = None,
                 filters: KernelFilters | None = None,
                 assessment_buffers: RecycledBuffers | None = None,
                 aircraft: AircraftErrors | None = None) -> HostSensing:
    """:func:`sense` with the fused CPU kernel on NumPy arrays (the simulator's fused step).

    Args:
        position_m: ``(R, N, 2)``; ``active`` ``(R, N)`` bool; ``speed``, ``heading``,
            ``to_goal``, ``previous_action``: ``(R, N)`` own-block values in
            ``position_m``'s dtype (float32 or float64, as :func:`sense` takes them).
        buffers: Where large observation and id tables come from (then they are tensors).
        threat: Write the rows under the adversarial degradation (see :func:`sense`).
        filters: Safety filters after ``threat`` (:attr:`HostSensing.assessed`, in storage
            from ``assessment_buffers``: tensors handed out each step, recycled once unreferenced).
        aircraft: Per-aircraft errors the rows are written under (see :func:`sense`).
    """
    rows, n = active.shape
    k = layout.num_intruders
    size = layout.size
    numel = rows * n * size
    # One spare element after the rows (see build_observation).
    # The kernel writes every element of the rows and the ids (zeros and -1 where empty), so
    # their storage is taken unfilled.
    if buffers is not None and buffers.recycles(numel + 1, _TORCH_DTYPES[position_m.dtype]):
        storage = buffers.empty(numel + 1, _TORCH_DTYPES[position_m.dtype], torch.device("cpu"))
        storage[numel] = 0
        observation = storage.as_strided((rows, n, size), (n * size, size, 1))
        rows_out = observation.numpy()
    else:
        flat = np.empty(numel + 1, position_m.dtype)
        flat[numel] = 0
        observation = rows_out = flat[:numel].reshape(rows, n, size)
    # Large id tables come from recycled storage (the torch tensor is what is handed out,
    # so the pool sees its references); small ones the kernel allocates itself.
    ids = None
    if buffers is not None and buffers.recycles(rows * n * k, torch.long):
        ids = buffers.empty(rows * n * k, torch.long, torch.device("cpu")).view(rows, n, k)
    assessed = None
    if filters is not None:
        count, cells = filters[0].shape[0], rows * n
        dtype = _TORCH_DTYPES[position_m.dtype]
        storage = (assessment_buffers.empty(count * cells * 4, dtype, torch.device("cpu"))
                   if assessment_buffers is not None else torch.empty(count * cells * 4, dtype=dtype))
        assessed = (storage[:count * cells * 3].view(count, cells, 3), storage[count * cells * 3:].view(count, cells))
    out = sensing_kernel.sense_rows(position_m, active, speed, heading, to_goal, previous_action,
                                    float(layout.sensing_range_m), k, rows_out,
                                    _NO_IDS if ids is None else ids.numpy(), threat, filters,
                                    None if assessed is None else (assessed[0].numpy(), assessed[1].numpy()),
                                    aircraft)
    nearest = torch.from_numpy(out[9]).sqrt_()  # torch's sqrt, as the torch path takes it
    return HostSensing(observation, nearest, out[10] if ids is None else ids, out[:5], out[5:9], assessed)
