"""Observation rows seen as (observer, intruder) pairs in the paper's symbols.

For observer ``i`` (one observation row) and its intruder slot ``k`` holding aircraft ``j``,
every pair quantity comes straight from the row, read through
:class:`~uas_sep_env.layout.ObservationLayout` (never by hard-coded slices):

* ``r = p_i - p_j`` is the *negated* ``(rel_east, rel_north)`` of the slot (the layout stores
  intruder minus own);
* ``v_i``, ``psi_i`` are the own ``speed`` and ``heading``; ``v_j``, ``psi_j`` the slot's;
* ``valid`` is the slot's validity flag, ``active`` whether the row belongs to a flying
  aircraft.

Rows of inactive aircraft and invalid slots are zeros; :func:`write_pairs` keeps them zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from uas_sep_env.layout import ObservationLayout

__all__ = ["PairState", "read_pairs", "write_pairs", "infer_active", "layout_for", "as_rows"]


@dataclass(frozen=True)
class PairState:
    """The pair view of a batch of observation rows ``(..., N, F)`` with ``K`` slots.

    Attributes:
        r: ``(..., N, K, 2)`` relative position ``p_i - p_j`` in m (zeros where invalid).
        own_speed: ``(..., N)`` ``v_i`` in m/s.
        own_heading: ``(..., N)`` ``psi_i`` in rad.
        distance_to_goal: ``(..., N)`` in m.
        speed: ``(..., N, K)`` intruder speed ``v_j`` in m/s.
        heading: ``(..., N, K)`` intruder heading ``psi_j`` in rad.
        valid: ``(..., N, K)`` bool, slot holds an intruder in view (implies ``active``).
        active: ``(..., N)`` bool, the row belongs to a flying aircraft.
    """

    r: torch.Tensor
    own_speed: torch.Tensor
    own_heading: torch.Tensor
    distance_to_goal: torch.Tensor
    speed: torch.Tensor
    heading: torch.Tensor
    valid: torch.Tensor
    active: torch.Tensor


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
               active: torch.Tensor | None = None) -> PairState:
    """Split rows ``(..., N, F)`` into the pair quantities (see module docstring).

    Args:
        layout: The observation layout.
        observation: ``(..., N, layout.size)`` rows.
        active: Optional ``(..., N)`` bool mask of flying aircraft; inferred from non-zero
            rows when omitted.
    """
    as_rows(observation, layout)
    own, intruders = layout.split(observation)
    if active is None:
        active = infer_active(observation)
    else:
        active = active.to(device=observation.device, dtype=torch.bool)
        active = active.reshape(observation.shape[:-1])
    east, north = layout.intruder_index("rel_east"), layout.intruder_index("rel_north")
    rel = torch.stack([intruders[..., east], intruders[..., north]], dim=-1)
    valid = (intruders[..., layout.intruder_index("valid")] > 0.5) & active.unsqueeze(-1)
    return PairState(
        r=-rel,
        own_speed=own[..., layout.own_index("speed")],
        own_heading=own[..., layout.own_index("heading")],
        distance_to_goal=own[..., layout.own_index("distance_to_goal")],
        speed=intruders[..., layout.intruder_index("speed")],
        heading=intruders[..., layout.intruder_index("heading")],
        valid=valid,
        active=active,
    )


def write_pairs(layout: ObservationLayout, observation: torch.Tensor, pairs: PairState,
                r: torch.Tensor, own_speed: torch.Tensor, speed: torch.Tensor,
                distance_to_goal: torch.Tensor | None = None) -> torch.Tensor:
    """New rows: ``observation`` with positions, speeds (and optionally the distance to
    goal) replaced; headings, previous actions and validity flags are copied.

    Replacements only land in valid slots and active rows, so invalid slots and inactive
    rows stay exactly as they were (zeros).

    Args:
        r: ``(..., N, K, 2)`` new ``p_i - p_j``.
        own_speed: ``(..., N)``; speed: ``(..., N, K)``; distance_to_goal: ``(..., N)``.
    """
    # A contiguous copy makes ``split`` return views, so the writes below land in ``out``.
    out = observation.clone(memory_format=torch.contiguous_format)
    own, intruders = layout.split(out)
    valid, active = pairs.valid, pairs.active
    east, north = layout.intruder_index("rel_east"), layout.intruder_index("rel_north")
    intruders[..., east] = torch.where(valid, -r[..., 0], intruders[..., east])
    intruders[..., north] = torch.where(valid, -r[..., 1], intruders[..., north])
    s = layout.intruder_index("speed")
    intruders[..., s] = torch.where(valid, speed, intruders[..., s])
    s = layout.own_index("speed")
    own[..., s] = torch.where(active, own_speed, own[..., s])
    if distance_to_goal is not None:
        g = layout.own_index("distance_to_goal")
        own[..., g] = torch.where(active, distance_to_goal, own[..., g])
    return out
