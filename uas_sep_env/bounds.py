"""The GNSS perturbation bounds ``kappa``: one object instead of repeated keyword arguments.

The seed paper bounds the perturbation ``xi`` componentwise, ``|xi - s|_inf <= kappa``, with
``kappa_x = kappa_y = 60 m`` and ``kappa_v = 2 m/s``; heading is assumed exact. Threat
models and safety filters take one :class:`GNSSBounds`; ``kappa_heading_rad`` is the slot
for heading uncertainty (0, the paper's assumption, by default).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from uas_sep_env.validation import check_nonnegative

__all__ = ["GNSSBounds", "PAPER_BOUNDS"]


@dataclass(frozen=True)
class GNSSBounds:
    """Per-quantity bound ``kappa`` of a GNSS error (each aircraft, each quantity).

    Args:
        kappa_pos_m: Position bound per axis (east, north), m (>= 0); paper 60.
        kappa_speed_mps: Ground-speed bound, m/s (>= 0); paper 2.
        kappa_heading_rad: Heading bound, rad in ``[0, pi]``; paper 0 (heading exact).
    """

    kappa_pos_m: float = 60.0
    kappa_speed_mps: float = 2.0
    kappa_heading_rad: float = 0.0

    def __post_init__(self) -> None:
        for name in ("kappa_pos_m", "kappa_speed_mps", "kappa_heading_rad"):
            object.__setattr__(self, name, check_nonnegative(getattr(self, name), name))
        if self.kappa_heading_rad > math.pi:
            raise ValueError(f"kappa_heading_rad must be in [0, pi], got {self.kappa_heading_rad}")

    def scaled(self, factor: float) -> GNSSBounds:
        """The bounds times ``factor`` (e.g. ``R_max``), heading capped at ``pi``."""
        return GNSSBounds(self.kappa_pos_m * factor, self.kappa_speed_mps * factor,
                          min(self.kappa_heading_rad * factor, math.pi))

    def to_dict(self) -> dict[str, float]:
        """Plain data."""
        return {"kappa_pos_m": self.kappa_pos_m, "kappa_speed_mps": self.kappa_speed_mps,
                "kappa_heading_rad": self.kappa_heading_rad}

    @classmethod
    def coerce(cls, value: Any, name: str = "bounds") -> GNSSBounds:
        """A :class:`GNSSBounds` from itself or a mapping of its fields (unknown keys are a
        ``TypeError``)."""
        if isinstance(value, GNSSBounds):
            return value
        if isinstance(value, dict):
            unknown = set(value) - {"kappa_pos_m", "kappa_speed_mps", "kappa_heading_rad"}
            if unknown:
                raise TypeError(f"{name}: unknown keys {sorted(unknown)}")
            return cls(**value)
        raise TypeError(f"{name} must be a GNSSBounds or a dict of its fields, got {type(value).__name__}")


PAPER_BOUNDS = GNSSBounds()
"""The seed paper's bounds: 60 m per axis, 2 m/s, heading exact."""
