"""Environment configuration shared by the Gymnasium and TorchRL adapters."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["SensingConfig"]


@dataclass(frozen=True)
class SensingConfig:
    """Remote ID sensing.

    Args:
        sensing_range_m: Traffic strictly within this range is observed (default 750 m).
        num_intruders: K, how many nearest intruders each aircraft observes (default 8).
    """

    sensing_range_m: float = 750.0
    num_intruders: int = 8

    def __post_init__(self) -> None:
        if isinstance(self.sensing_range_m, bool) or not isinstance(self.sensing_range_m, int | float):
            raise TypeError(f"sensing_range_m must be a number, got {self.sensing_range_m!r}")
        if not math.isfinite(self.sensing_range_m) or self.sensing_range_m <= 0:
            raise ValueError(f"sensing_range_m must be a finite number > 0, got {self.sensing_range_m!r}")
        if isinstance(self.num_intruders, bool) or not isinstance(self.num_intruders, int):
            raise TypeError(f"num_intruders must be an int, got {self.num_intruders!r}")
        if self.num_intruders < 1:
            raise ValueError(f"num_intruders must be >= 1, got {self.num_intruders}")
