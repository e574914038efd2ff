"""Physical constants of the sUAS separation problem (seed paper, "Problem Formulation").

All values are SI: metres, seconds, metres per second, radians.
"""

from __future__ import annotations

NMAC_DISTANCE_M: float = 100.0
"""Horizontal separation standard D_safe; two aircraft closer than this are an NMAC."""

SPEED_STEP_MPS: float = 2.57
"""Ground-speed change of one accelerate / decelerate action (about 5 kt)."""

MIN_SPEED_MPS: float = 7.5
"""Lowest commanded ground speed (MK30-like airframe)."""

MAX_SPEED_MPS: float = 36.0
"""Highest commanded ground speed (MK30-like airframe)."""

CRUISE_SPEED_MPS: float = 20.0
"""Speed at which every flight is spawned and against which delay is measured."""

STEP_S: float = 1.0
"""Decision and integration time step."""

NUM_ACTIONS: int = 3
"""Actions are encoded 0, 1, 2 meaning decelerate (-1), hold (0), accelerate (+1)."""

PACKAGE_VERSION: str = "0.1.0"
"""The package's version (``uas_sep_env.__version__``; pyproject.toml's ``version``), read by
checkpoints' metadata without importing the package root."""
