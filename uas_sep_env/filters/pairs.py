"""Observation rows seen as (observer, intruder) pairs in the paper's symbols.

For observer ``i`` (one observation row) and its intruder slot ``k`` holding aircraft ``j``,
every pair quantity comes straight from the row, read through
:class:`~uas_sep_env.layout.ObservationLayout` (never by hard-coded slices):

* ``r = p_i - p_j`` is the *negated* ``(rel_east, rel_north)`` of the slot (the layout stores
  intruder minus own);
* ``v_i``, ``psi_i`` are the own ``speed`` and ``heading``; ``v_j``, ``psi_j`` the slot's.

Only valid slots of active rows carry a pair, and real traffic fills few of the ``N x K``
slots, so the math works on the flat list of the ``Q`` valid pairs (:class:`PairList`,
one gather in, one scatter out, no Python loop over aircraft or pairs); per-row reductions
(most critical intruder, minimum over intruders) are segment reductions over the pairs of a
row. Rows of inactive aircraft and invalid slots are zeros; :func:`write_pairs` keeps them
zero. On CUDA, building the list synchronises once (``nonzero``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import torch

from uas_sep_env.layout import ObservationLayout

from .params import Parameter, flat_parameter, for_pairs, for_rows

__all__ = ["PairList", "SlotIndex", "read_pairs", "scan_slots", "flat_active", "write_pairs",
           "spare_copy", "has_spare", "writable", "infer_active", "layout_for", "as_rows",
           "check_finite_rows", "segment_min", "segment_first_min"]


@dataclass(frozen=True)
class SlotIndex:
    """The valid intruder slots of observation rows ``(B, N, F)``, as the simulator knows
    them (so stages need not scan the validity flags), sorted by ``(row, slot)``.

    Attributes:
        row: ``(Q,)`` long flat observation row ``b * N + i``.
        slot: ``(Q,)`` long intruder slot ``k``.
        group: ``(Q,)`` long batch row ``b``.
    """

    row: torch.Tensor
    slot: torch.Tensor
    group: torch.Tensor

    def to(self, device: torch.device) -> SlotIndex:
        return SlotIndex(self.row.to(device), self.slot.to(device), self.group.to(device))


@dataclass(frozen=True)
class PairList:
    """The ``Q`` valid (observer, slot) pairs of observation rows ``(..., N, F)``.

    Rows are numbered flat, ``row = b * N + n`` over the ``R = prod(...) * N`` rows; all
    per-pair tensors are ``(Q,)``, sorted by ``(row, slot)``.

    Attributes:
        shape: Shape ``(..., N, F)`` of the observation.
        num_slots: ``K``.
        row: ``(Q,)`` long, flat row of the observer.
        slot: ``(Q,)`` long, intruder slot ``k``.
        r_east, r_north: ``(Q,)`` relative position ``p_i - p_j`` in m.
        speed, heading: ``(Q,)`` intruder speed ``v_j`` (m/s) and heading ``psi_j`` (rad).
        own_speed, own_heading: ``(Q,)`` the observer's ``v_i``, ``psi_i`` per pair.
        row_speed, row_heading, row_goal: ``(R,)`` own speed, heading and distance to goal.
        given_active: ``(R,)`` bool mask passed by the caller, if any (see :attr:`active`).
    """

    shape: torch.Size
    num_slots: int
    row: torch.Tensor
    slot: torch.Tensor
    r_east: torch.Tensor
    r_north: torch.Tensor
    speed: torch.Tensor
    heading: torch.Tensor
    own_speed: torch.Tensor
    own_heading: torch.Tensor
    row_speed: torch.Tensor
    row_heading: torch.Tensor
    row_goal: torch.Tensor
    given_active: torch.Tensor | None = None

    given_group: torch.Tensor | None = None

    @cached_property
    def group(self) -> torch.Tensor:
        """``(Q,)`` long, flat batch index ``b`` of each pair (for per-batch-row parameters)."""
        if self.given_group is not None:
            return self.given_group
        return torch.div(self.row, self.num_aircraft, rounding_mode="floor")

    @cached_property
    def active(self) -> torch.Tensor:
        """``(R,)`` bool, rows of flying aircraft: the given mask, else rows whose own speed
        is non-zero (inactive rows are zeros; a flying aircraft is at 7.5 m/s or more)."""
        if self.given_active is not None:
            return self.given_active
        return self.row_speed != 0

    @property
    def num_rows(self) -> int:
        """``R``, the number of observation rows."""
        return self.row_speed.shape[0]

    @property
    def num_aircraft(self) -> int:
        """``N``, rows per batch entry."""
        return self.shape[-2]

    @cached_property
    def own_direction(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``d_i = (cos psi_i, sin psi_i)`` per pair, two ``(Q,)`` tensors."""
        return torch.cos(self.own_heading), torch.sin(self.own_heading)

    @cached_property
    def direction(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``d_j = (cos psi_j, sin psi_j)`` per pair, two ``(Q,)`` tensors."""
        return torch.cos(self.heading), torch.sin(self.heading)

    def relative_velocity(self, own_speed: torch.Tensor | None = None,
                          speed: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``v_rel = v_i d_i - v_j d_j`` per pair (east, north), for the observed speeds or
        the given ``(Q,)`` (or ``(C, Q)``) ones."""
        v_i = self.own_speed if own_speed is None else own_speed
        v_j = self.speed if speed is None else speed
        (ci, si), (cj, sj) = self.own_direction, self.direction
        return v_i * ci - v_j * cj, v_i * si - v_j * sj

    def pair_parameter(self, value: Parameter, name: str) -> Parameter:
        """A number or per-batch-row tensor (batch shape ``(...)``) as a per-pair value."""
        flat = flat_parameter(value, self.shape[:-2], self.r_east, name)
        return for_pairs(flat, self.group)

    def row_parameter(self, value: Parameter, name: str) -> Parameter:
        """A number or per-batch-row tensor as a per-row value."""
        flat = flat_parameter(value, self.shape[:-2], self.r_east, name)
        return for_rows(flat, self.num_aircraft)

    def gather_row(self, per_row: torch.Tensor) -> torch.Tensor:
        """``(R,)`` per-row values to ``(Q,)`` per-pair values."""
        return per_row.index_select(0, self.row)

    def dense(self, values: torch.Tensor, fill: float = 0.0) -> torch.Tensor:
        """``(Q, ...)`` per-pair values to ``(..., N, K, ...)``, ``fill`` elsewhere."""
        out = values.new_full((self.num_rows * self.num_slots, *values.shape[1:]), fill)
        out[self.row * self.num_slots + self.slot] = values
        return out.reshape(*self.shape[:-1], self.num_slots, *values.shape[1:])

    def dense_rows(self, values: torch.Tensor) -> torch.Tensor:
        """``(R, ...)`` per-row values to ``(..., N, ...)``."""
        return values.reshape(*self.shape[:-1], *values.shape[1:])

    def scatter_rows(self, base: torch.Tensor, values: torch.Tensor,
                     where: torch.Tensor) -> torch.Tensor:
        """``(R,)`` copy of ``base`` with, for each row, the value of its one pair marked in
        ``where`` (at most one per row; e.g. :func:`segment_first_min`). Sync-free on CUDA."""
        # Unmarked pairs write into a spare entry that is dropped afterwards.
        out = torch.cat([base, base.new_zeros(1)])
        index = torch.where(where, self.row, self.num_rows)
        return out.scatter_(0, index, values.to(out.dtype))[: self.num_rows]


def as_rows(observation: torch.Tensor, layout: ObservationLayout) -> torch.Tensor:
    """Check that ``observation`` is a floating tensor ``(..., N, layout.size)``.

    Raises:
        TypeError: not a floating tensor.
        ValueError: fewer than two dimensions or a last dimension other than ``layout.size``.
    """
    if not isinstance(observation, torch.Tensor):
        raise TypeError(f"observation must be a torch.Tensor, got {type(observation).__name__}")
    if not observation.dtype.is_floating_point:
        raise TypeError(f"observation must be floating point, got dtype {observation.dtype}")
    if observation.ndim < 2 or observation.shape[-1] != layout.size:
        raise ValueError(f"observation must have shape (..., N, {layout.size}) for "
                         f"{layout.num_intruders} intruder slots, got {tuple(observation.shape)}")
    return observation


def check_finite_rows(layout: ObservationLayout, observation: torch.Tensor,
                      name: str = "observation") -> torch.Tensor:
    """Reject rows a filter must not act on: any NaN or +-inf entry, and validity flags
    other than exactly 0 or 1 (a NaN flag would silently drop an intruder).

    Raises:
        ValueError: naming the first offending entry.
    """
    as_rows(observation, layout)
    if _clean_by_kernel(layout, observation):
        return observation
    # One reduction detects any non-finite entry (NaN and inf propagate through a sum); a sum
    # that overflowed on finite entries is told apart by the entrywise check.
    if not bool(torch.isfinite(observation.sum())) and not bool(torch.isfinite(observation).all()):
        bad = (~torch.isfinite(observation)).nonzero()[0].tolist()
        raise ValueError(f"{name} must be finite; entry {tuple(bad)} is "
                         f"{observation[tuple(bad)].item()}")
    k = layout.num_intruders
    valid = observation[..., layout.own_size:].reshape(*observation.shape[:-1], k, layout.intruder_size)
    flags = valid[..., layout.intruder_index("valid")]
    if not bool(((flags == 0) | (flags == 1)).all()):
        bad = (~((flags == 0) | (flags == 1))).nonzero()[0].tolist()
        raise ValueError(f"{name}: intruder validity flags must be exactly 0 or 1; slot "
                         f"{tuple(bad)} holds {flags[tuple(bad)].item()}")
    return observation


def _clean_by_kernel(layout: ObservationLayout, observation: torch.Tensor) -> bool:
    """The one-pass CPU check (numba) where it applies; ``False`` means "not shown clean"
    (the torch checks then run and name the offending entry)."""
    from . import pair_kernel  # lazy: pair_kernel is optional (numba)

    if (not pair_kernel.AVAILABLE or observation.device.type != "cpu" or observation.requires_grad
            or observation.dtype not in (torch.float32, torch.float64) or not observation.is_contiguous()):
        return False
    return pair_kernel.rows_are_clean(observation.detach().numpy().reshape(-1), layout.size,
                                      layout.own_size, layout.intruder_size,
                                      layout.intruder_index("valid"))


def layout_for(size: int) -> ObservationLayout:
    """The layout whose rows have ``size`` columns (only feature positions are used).

    Raises:
        ValueError: ``size`` is not ``own_size + K * intruder_size`` for any ``K >= 1``.
    """
    base = ObservationLayout(num_intruders=1)
    k, rest = divmod(size - base.own_size, base.intruder_size)
    if rest or k < 1:
        raise ValueError(f"an observation row of {size} columns matches no layout "
                         f"({base.own_size} own + K x {base.intruder_size} intruder columns)")
    return ObservationLayout(num_intruders=k)


def infer_active(observation: torch.Tensor) -> torch.Tensor:
    """``(..., N)`` bool: rows that are not all zeros (inactive rows are zeros by contract;
    a flying aircraft always has a speed of at least 7.5 m/s)."""
    return (observation != 0).any(dim=-1)


def read_pairs(layout: ObservationLayout, observation: torch.Tensor,
               active: torch.Tensor | None = None, index: SlotIndex | None = None) -> PairList:
    """The list of valid pairs of rows ``(..., N, layout.size)`` (module docstring).

    Args:
        layout: The observation layout.
        observation: ``(..., N, layout.size)`` rows.
        active: Optional ``(..., N)`` bool mask of flying aircraft (rows it marks inactive
            must be zeros, as the environments guarantee); inferred from the own speed
            when omitted.
        index: The valid slots when already known (the simulator's own pair list,
            :meth:`~uas_sep_env.simulator.core.BatchedAirspace.slot_index`); saves scanning the
            validity flags.
    """
    as_rows(observation, layout)
    f, k = observation.shape[-1], layout.num_intruders
    flat = observation.reshape(-1, f)
    given = None if active is None else flat_active(active, observation)
    group = None
    if index is None:
        row, slot = scan_slots(layout, flat)
    else:
        row, slot, group = index.row, index.slot, index.group
    source, start = _slot_starts(layout, flat, row, slot)

    def column(name: str) -> torch.Tensor:
        return source.index_select(0, start + layout.intruder_index(name))

    row_speed = flat[:, layout.own_index("speed")]
    row_heading = flat[:, layout.own_index("heading")]
    return PairList(
        shape=observation.shape, num_slots=k, row=row, slot=slot,
        r_east=-column("rel_east"), r_north=-column("rel_north"),
        speed=column("speed"), heading=column("heading"),
        own_speed=row_speed.index_select(0, row), own_heading=row_heading.index_select(0, row),
        row_speed=row_speed, row_heading=row_heading,
        row_goal=flat[:, layout.own_index("distance_to_goal")], given_active=given,
        given_group=group,
    )


def flat_active(active: torch.Tensor, observation: torch.Tensor) -> torch.Tensor:
    """A ``(..., N)`` mask of flying aircraft for rows ``(..., N, F)`` as ``(R,)`` bool.

    Raises:
        ValueError: ``active`` does not have one entry per row.
    """
    flat = active.to(device=observation.device, dtype=torch.bool).reshape(-1)
    if flat.shape[0] != observation.numel() // observation.shape[-1]:
        raise ValueError(f"active must have shape {tuple(observation.shape[:-1])}, got {tuple(active.shape)}")
    return flat


def scan_slots(layout: ObservationLayout, flat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(row, slot)`` ``(Q,)`` long of the valid intruder slots of flat rows ``(R, F)``,
    sorted by ``(row, slot)``, found from the validity flags."""
    k = layout.num_intruders
    slots = flat[:, layout.own_size:].reshape(-1, k, layout.intruder_size)
    # Inactive rows are zeros by contract, so the validity flag alone finds the pairs (a
    # given ``active`` mask is used for the rows' own quantities only).
    valid = slots[..., layout.intruder_index("valid")] > 0.5
    flat_index = valid.reshape(-1).nonzero().squeeze(-1)
    row = torch.div(flat_index, k, rounding_mode="floor")
    return row, flat_index - row * k


def _slot_starts(layout: ObservationLayout, flat: torch.Tensor, row: torch.Tensor,
                 slot: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The flat storage of rows ``(R, F)`` and the offset of each pair's slot in it, to
    gather slot columns straight from the rows (contiguous results: elementwise math on
    strided views is several times slower on CPU)."""
    f = flat.shape[-1]
    start = row * f + (layout.own_size + slot * layout.intruder_size)
    source = flat.reshape(-1) if flat.is_contiguous() else flat.contiguous().reshape(-1)
    return source, start


def has_spare(observation: torch.Tensor) -> bool:
    """Whether ``observation`` is contiguous with one spare element after it in its storage
    (as :func:`spare_copy` and the simulator's observations are), so :func:`write_pairs`
    can write into it in place."""
    if not observation.is_contiguous():
        return False
    needed = (observation.storage_offset() + observation.numel() + 1) * observation.element_size()
    return observation.untyped_storage().nbytes() >= needed


def writable(observation: torch.Tensor, in_place: bool) -> torch.Tensor:
    """``observation`` itself when ``in_place`` and it has a spare element (the caller owns
    it), else a :func:`spare_copy`."""
    return observation if in_place and has_spare(observation) else spare_copy(observation)


def spare_copy(observation: torch.Tensor) -> torch.Tensor:
    """A contiguous copy of ``observation`` whose storage has one spare element at the end,
    for :func:`write_pairs` (reading the pairs from the fresh copy keeps it cache-hot)."""
    shape = observation.shape
    strides = [1] * len(shape)
    for d in range(len(shape) - 2, -1, -1):
        strides[d] = strides[d + 1] * shape[d + 1]
    # One view operator (as_strided) rather than a slice and a view: each costs microseconds.
    out = observation.new_empty(observation.numel() + 1).as_strided(shape, strides)
    return out.copy_(observation)


def write_pairs(layout: ObservationLayout, observation: torch.Tensor, pairs: PairList,
                r_east: torch.Tensor, r_north: torch.Tensor, speed: torch.Tensor,
                own_speed: torch.Tensor | None = None, goal: torch.Tensor | None = None,
                own_from: torch.Tensor | None = None, out: torch.Tensor | None = None,
                heading: torch.Tensor | None = None, own_heading: torch.Tensor | None = None
                ) -> torch.Tensor:
    """New rows: ``observation`` with the pairs' relative positions and intruder speeds
    replaced (``(Q,)`` each) and optionally the intruder headings (``(Q,)``), the own speed,
    own heading and distance to goal.

    With ``own_from`` (``(Q,)`` bool, at most one marked pair per row) ``own_speed`` /
    ``goal`` are per-pair ``(Q,)`` values and each marked pair writes its row's; without it
    they are per-row ``(R,)`` values written to every active row. Everything else is
    copied, so invalid slots and inactive rows stay exactly as they were (zeros).

    ``out``: a :func:`spare_copy` of ``observation`` to write into in place (else one is
    made). ``pairs`` may have been read from it.
    """
    f, numel = observation.shape[-1], observation.numel()
    active = pairs.active if own_from is None else None  # before any own column changes
    if out is None:
        out = spare_copy(observation)
    # The spare element at the end takes the writes of unmarked pairs (sync-free masking).
    storage = out.as_strided((numel + 1,), (1,), out.storage_offset())
    dtype = storage.dtype
    start = pairs.row * f + (layout.own_size + pairs.slot * layout.intruder_size)
    storage.index_copy_(0, start + layout.intruder_index("rel_east"), r_east.neg().to(dtype))
    storage.index_copy_(0, start + layout.intruder_index("rel_north"), r_north.neg().to(dtype))
    storage.index_copy_(0, start + layout.intruder_index("speed"), speed.to(dtype))
    if heading is not None:
        storage.index_copy_(0, start + layout.intruder_index("heading"), heading.to(dtype))
    table = out.view(-1, f)
    for name, values in (("speed", own_speed), ("heading", own_heading), ("distance_to_goal", goal)):
        if values is None:
            continue
        c = layout.own_index(name)
        if own_from is not None:
            # Unmarked pairs point at the spare element (index numel); it is never read.
            storage.index_put_((torch.where(own_from, pairs.row * f + c, numel),), values.to(dtype))
        else:
            table[:, c] = torch.where(active, values, table[:, c])
    return out


def segment_min(values: torch.Tensor, pairs: PairList) -> torch.Tensor:
    """``(R,)`` minimum of per-pair ``values`` over each row's pairs; ``+inf`` without any."""
    out = values.new_full((pairs.num_rows,), float("inf"))
    return out.scatter_reduce(0, pairs.row, values, reduce="amin", include_self=True)


def segment_first_min(values: torch.Tensor, pairs: PairList) -> torch.Tensor:
    """``(Q,)`` bool marking, in each row, the pair with the lowest value (ties: lowest
    slot, i.e. the nearer intruder). Exactly one pair per row that has pairs."""
    low = segment_min(values, pairs).index_select(0, pairs.row)
    candidate = values <= low
    slot = torch.where(candidate, pairs.slot, pairs.num_slots)
    first = torch.full((pairs.num_rows,), pairs.num_slots, dtype=slot.dtype, device=slot.device)
    first = first.scatter_reduce(0, pairs.row, slot, reduce="amin", include_self=True)
    return candidate & (pairs.slot == first.index_select(0, pairs.row))
