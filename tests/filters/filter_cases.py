"""Hand-built observation rows for the filter math, and random rows for property tests
(imported by the tests of this folder; not a test module)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from uas_sep_env.layout import ObservationLayout

LAYOUT2 = ObservationLayout(num_intruders=2)


def rows(layout: ObservationLayout, aircraft: list[tuple[tuple[float, float, float, float],
                                                         list[tuple[float, float, float, float]]]],
         dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """Observation rows ``(N, F)``: one entry per aircraft ``((speed, heading, goal, prev),
    [(rel_east, rel_north, speed, heading), ...])``; ``None`` for an inactive row."""
    out = torch.zeros(len(aircraft), layout.size, dtype=dtype)
    for i, entry in enumerate(aircraft):
        if entry is None:
            continue
        own, intruders = entry
        for name, value in zip(("speed", "heading", "distance_to_goal", "previous_action"), own,
                               strict=True):
            out[i, layout.own_index(name)] = value
        for k, slot in enumerate(intruders):
            for name, value in zip(("rel_east", "rel_north", "speed", "heading", "valid"),
                                   (*slot, 1.0), strict=True):
                out[i, layout.intruder_column(k, name)] = value
    return out


EAST, NORTH, WEST = 0.0, math.pi / 2, math.pi
SOUTH_EAST = -math.pi / 4

# One observer (own at the origin, flying east) per geometry; truth, paper symbols in tests.
HEAD_ON = ((20.0, EAST, 5000.0, 0.0), [(400.0, 0.0, 20.0, WEST)])
CROSSING = ((20.0, EAST, 5000.0, 0.0), [(300.0, -300.0, 20.0, NORTH)])
IN_TRAIL = ((30.0, EAST, 5000.0, 1.0), [(200.0, 0.0, 20.0, EAST)])
MERGING = ((20.0, EAST, 5000.0, -1.0), [(150.0, 150.0, 20.0, SOUTH_EAST)])


def random_rows(seed: int, layout: ObservationLayout = LAYOUT2, batch: int = 2, n: int = 3,
                dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """Random but well-formed rows ``(batch, n, F)``: random activity and validity, inactive
    rows and invalid slots zero, some relative-position components exactly zero."""
    rng = np.random.default_rng(seed)
    k = layout.num_intruders
    own = np.stack([rng.uniform(7.5, 36.0, (batch, n)), rng.uniform(-math.pi, math.pi, (batch, n)),
                    rng.uniform(0.0, 15_000.0, (batch, n)),
                    rng.integers(-1, 2, (batch, n)).astype(float)], -1)
    rel = rng.uniform(-700.0, 700.0, (batch, n, k, 2))
    rel[rng.random((batch, n, k, 2)) < 0.1] = 0.0
    rel[rng.random((batch, n, k, 2)) < 0.2] *= 0.05  # close pairs: |r~| < 2 delta_p happens
    slots = np.concatenate([rel, rng.uniform(7.5, 36.0, (batch, n, k, 1)),
                            rng.uniform(-math.pi, math.pi, (batch, n, k, 1)),
                            np.ones((batch, n, k, 1))], -1)
    valid = rng.random((batch, n, k)) < 0.7
    active = rng.random((batch, n)) < 0.8
    slots = slots * (valid & active[..., None])[..., None]
    own = own * active[..., None]
    return torch.as_tensor(np.concatenate([own, slots.reshape(batch, n, -1)], -1), dtype=dtype)



@dataclass(frozen=True)
class DensePairs:
    """Dense pair view read straight from the layout (independent of the package's
    :class:`~uas_sep_env.filters.pairs.PairList`): ``r = p_i - p_j`` ``(..., N, K, 2)``,
    own ``(..., N)`` and intruder ``(..., N, K)`` quantities, masks."""

    r: torch.Tensor
    own_speed: torch.Tensor
    own_heading: torch.Tensor
    distance_to_goal: torch.Tensor
    speed: torch.Tensor
    heading: torch.Tensor
    valid: torch.Tensor
    active: torch.Tensor


def dense_pairs(layout: ObservationLayout, observation: torch.Tensor,
                active: torch.Tensor | None = None) -> DensePairs:
    own, slots = layout.split(observation)
    if active is None:
        active = (observation != 0).any(-1)
    col = layout.intruder_index
    rel = torch.stack([slots[..., col("rel_east")], slots[..., col("rel_north")]], -1)
    return DensePairs(
        r=-rel, own_speed=own[..., layout.own_index("speed")],
        own_heading=own[..., layout.own_index("heading")],
        distance_to_goal=own[..., layout.own_index("distance_to_goal")],
        speed=slots[..., col("speed")], heading=slots[..., col("heading")],
        valid=(slots[..., col("valid")] > 0.5) & active.unsqueeze(-1), active=active,
    )


@dataclass(frozen=True)
class DenseWorstCase:
    """A :class:`~uas_sep_env.filters.worst_case.PairWorstCase` scattered to ``(..., N, K)``
    (``inf`` barrier in empty slots)."""

    r: torch.Tensor
    own_speed: torch.Tensor
    speed: torch.Tensor
    barrier: torch.Tensor


def dense_worst_case(per_pair) -> DenseWorstCase:  # noqa: ANN001
    d = per_pair.pairs.dense
    return DenseWorstCase(r=d(torch.stack([per_pair.r_east, per_pair.r_north], -1)),
                          own_speed=d(per_pair.own_speed), speed=d(per_pair.speed),
                          barrier=d(per_pair.barrier, float("inf")))
