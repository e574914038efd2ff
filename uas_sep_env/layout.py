"""The one definition of the per-aircraft observation layout.

Every consumer (the simulator, the Gymnasium and TorchRL envs, the degradation and filter
wrappers, the policies, the tests and the README table) reads feature positions, units and
bounds from :class:`ObservationLayout`; nobody slices observations by magic numbers.

A row is ``own block`` followed by ``num_intruders`` intruder slots::

    [speed, heading, distance_to_goal, previous_action,
     (rel_east, rel_north, speed, heading, valid) x num_intruders]

Positions are world-frame east/north metres, relative positions are *intruder minus own*,
speeds are ground speeds in m/s, headings are radians counter-clockwise from east in
``[-pi, pi]``. Intruder slots are sorted by true distance, nearest first; empty slots and
rows of inactive aircraft are all zeros (``valid = 0``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from uas_sep_env.constants import MAX_SPEED_MPS

__all__ = ["Feature", "ObservationLayout", "OWN_FEATURES", "INTRUDER_FEATURES"]


@dataclass(frozen=True)
class Feature:
    """One observation feature: its name, unit and description."""

    name: str
    unit: str
    description: str


OWN_FEATURES: tuple[Feature, ...] = (
    Feature("speed", "m/s", "own ground speed"),
    Feature("heading", "rad", "own heading, counter-clockwise from east"),
    Feature("distance_to_goal", "m", "distance left along the own route"),
    Feature("previous_action", "-", "last commanded speed change in {-1, 0, +1}"),
)

INTRUDER_FEATURES: tuple[Feature, ...] = (
    Feature("rel_east", "m", "intruder east position minus own east position"),
    Feature("rel_north", "m", "intruder north position minus own north position"),
    Feature("speed", "m/s", "intruder ground speed"),
    Feature("heading", "rad", "intruder heading, counter-clockwise from east"),
    Feature("valid", "-", "1 if the slot holds an intruder in sensing range, else 0"),
)


@dataclass(frozen=True)
class ObservationLayout:
    """Feature positions, units and bounds of one aircraft's observation row.

    Args:
        num_intruders: K, the number of nearest-intruder slots.
        sensing_range_m: Remote ID reception range; bounds the relative positions.
        max_distance_to_goal_m: Longest route length; bounds ``distance_to_goal``.
        position_margin_m: Extra slack on position-derived bounds, for wrappers whose
            observations may sit outside the true geometry (e.g. GNSS degradation).
        speed_margin_mps: Extra slack on speed bounds, likewise.
    """

    num_intruders: int = 8
    sensing_range_m: float = 750.0
    max_distance_to_goal_m: float = 15_000.0
    position_margin_m: float = 0.0
    speed_margin_mps: float = 0.0
    own_features: tuple[Feature, ...] = field(default=OWN_FEATURES, repr=False)
    intruder_features: tuple[Feature, ...] = field(default=INTRUDER_FEATURES, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.num_intruders, int) or self.num_intruders < 1:
            raise ValueError(f"num_intruders must be an int >= 1, got {self.num_intruders!r}")
        for name in ("sensing_range_m", "max_distance_to_goal_m"):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        for name in ("position_margin_m", "speed_margin_mps"):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")

    # ----------------------------------------------------------------- sizes and indices
    @property
    def own_size(self) -> int:
        """Number of own-block features."""
        return len(self.own_features)

    @property
    def intruder_size(self) -> int:
        """Number of features per intruder slot."""
        return len(self.intruder_features)

    @property
    def size(self) -> int:
        """Length of one observation row."""
        return self.own_size + self.num_intruders * self.intruder_size

    def own_index(self, name: str) -> int:
        """Column of own feature ``name`` within a row."""
        for i, feature in enumerate(self.own_features):
            if feature.name == name:
                return i
        raise KeyError(f"unknown own feature {name!r}; known: {[f.name for f in self.own_features]}")

    def intruder_index(self, name: str) -> int:
        """Column of intruder feature ``name`` within one intruder slot (after :meth:`split`)."""
        for i, feature in enumerate(self.intruder_features):
            if feature.name == name:
                return i
        known = [f.name for f in self.intruder_features]
        raise KeyError(f"unknown intruder feature {name!r}; known: {known}")

    def intruder_column(self, slot: int, name: str) -> int:
        """Column of feature ``name`` of intruder ``slot`` within a flat row."""
        if not 0 <= slot < self.num_intruders:
            raise IndexError(f"slot must be in [0, {self.num_intruders}), got {slot}")
        return self.own_size + slot * self.intruder_size + self.intruder_index(name)

    # ----------------------------------------------------------------- split and join
    def split(self, rows):  # type: ignore[no-untyped-def]
        """Split ``(..., size)`` rows into own ``(..., own_size)`` and intruders
        ``(..., num_intruders, intruder_size)``. Works for NumPy arrays and torch tensors."""
        if rows.shape[-1] != self.size:
            raise ValueError(f"observation rows must have last dimension {self.size}, "
                             f"got shape {tuple(rows.shape)}")
        own = rows[..., : self.own_size]
        intruders = rows[..., self.own_size :].reshape(
            *rows.shape[:-1], self.num_intruders, self.intruder_size
        )
        return own, intruders

    def join(self, own, intruders):  # type: ignore[no-untyped-def]
        """Inverse of :meth:`split`: ``(..., own_size)`` and ``(..., K, intruder_size)`` to rows."""
        flat = intruders.reshape(*intruders.shape[:-2], self.num_intruders * self.intruder_size)
        if isinstance(own, np.ndarray):
            return np.concatenate([own, flat], axis=-1)
        import torch

        return torch.cat([own, flat], dim=-1)

    # ----------------------------------------------------------------- bounds
    def own_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of the own block, float32 arrays of shape ``(own_size,)``."""
        dv, dp = self.speed_margin_mps, self.position_margin_m
        # Inactive rows are zeros, so the lower speed bound is 0 (less any margin).
        low = np.array([-dv, -math.pi, -dp, -1.0], dtype=np.float32)
        high = np.array(
            [MAX_SPEED_MPS + dv, math.pi, self.max_distance_to_goal_m + dp, 1.0], dtype=np.float32
        )
        return low, high

    def intruder_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of one intruder slot, shape ``(intruder_size,)``."""
        reach = self.sensing_range_m + self.position_margin_m
        dv = self.speed_margin_mps
        low = np.array([-reach, -reach, -dv, -math.pi, 0.0], dtype=np.float32)
        high = np.array([reach, reach, MAX_SPEED_MPS + dv, math.pi, 1.0], dtype=np.float32)
        return low, high

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of a full row, float32 arrays of shape ``(size,)``."""
        own_low, own_high = self.own_bounds()
        int_low, int_high = self.intruder_bounds()
        low = np.concatenate([own_low, np.tile(int_low, self.num_intruders)])
        high = np.concatenate([own_high, np.tile(int_high, self.num_intruders)])
        return low, high

    def scale(self) -> np.ndarray:
        """A positive per-column scale (the larger absolute bound) for policy-side normalisation."""
        low, high = self.bounds()
        return np.maximum(np.abs(low), np.abs(high)).astype(np.float32)

    def with_margins(self, position_margin_m: float, speed_margin_mps: float) -> ObservationLayout:
        """A copy whose bounds are widened by the given margins (added to the existing ones)."""
        return ObservationLayout(
            num_intruders=self.num_intruders,
            sensing_range_m=self.sensing_range_m,
            max_distance_to_goal_m=self.max_distance_to_goal_m,
            position_margin_m=self.position_margin_m + position_margin_m,
            speed_margin_mps=self.speed_margin_mps + speed_margin_mps,
        )

    # ----------------------------------------------------------------- documentation
    def markdown_table(self) -> str:
        """The observation table that the README shows (checked against it by a test)."""
        lines = ["| columns | block | feature | unit | description |", "|---|---|---|---|---|"]
        for i, f in enumerate(self.own_features):
            lines.append(f"| {i} | own | `{f.name}` | {f.unit} | {f.description} |")
        start = self.own_size
        stride = self.intruder_size
        for i, f in enumerate(self.intruder_features):
            first = start + i
            lines.append(
                f"| {first} + {stride}k | intruder k | `{f.name}` | {f.unit} | {f.description} |"
            )
        return "\n".join(lines)
