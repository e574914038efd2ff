"""Environment configuration shared by the Gymnasium and TorchRL adapters."""

from __future__ import annotations

from dataclasses import dataclass

from uas_sep_env.validation import check_int, check_number

__all__ = ["SensingConfig", "MAX_NUM_INTRUDERS", "MAX_SENSING_RANGE_M"]

MAX_NUM_INTRUDERS: int = 64
"""Most intruder slots K an observation may have. A row holds ``4 + 5 K`` features and the
sensing and policy cost grow with ``K``; 64 is eight times the default and more aircraft than
fly within any realistic Remote ID range of one drone, while ``K = 10**6`` would make every
observation row megabytes long."""

MAX_SENSING_RANGE_M: float = 50_000.0
"""Largest Remote ID sensing range (m). Remote ID broadcasts (Bluetooth, Wi-Fi) reach a few
kilometres; 50 km is far beyond that, and float32 relative positions at 50 km still resolve
about 4 mm."""


@dataclass(frozen=True)
class SensingConfig:
    """Remote ID sensing.

    Args:
        sensing_range_m: Traffic strictly within this range is observed (default 750 m;
            ``(0, MAX_SENSING_RANGE_M]``).
        num_intruders: K, how many nearest intruders each aircraft observes (default 8;
            ``1 .. MAX_NUM_INTRUDERS``).

    Python and NumPy numbers are accepted (stored as ``float`` / ``int``); booleans are not.
    """

    sensing_range_m: float = 750.0
    num_intruders: int = 8

    def __post_init__(self) -> None:
        object.__setattr__(self, "sensing_range_m", check_number(
            self.sensing_range_m, "sensing_range_m", 0.0, MAX_SENSING_RANGE_M, "m", low_open=True))
        object.__setattr__(self, "num_intruders", check_int(self.num_intruders, "num_intruders", 1,
                                                            MAX_NUM_INTRUDERS))
