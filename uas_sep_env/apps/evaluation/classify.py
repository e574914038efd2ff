"""Classify an NMAC from its :class:`~uas_sep_env.apps.evaluation.encounters.EncounterWindow`.

**Geometry** (true headings): ``"in-trail"`` when the two tracks were within
:data:`PARALLEL_DEG` of each other over the whole window, ``"merge"`` when they converged to
within it (one route joining the other's), ``"head-on"`` when opposed within
:data:`PARALLEL_DEG` at the onset, otherwise ``"crossing"``; ``crossing_angle_deg`` is the
angle between the tracks at the onset.

**Filter involvement** (action stages), first match of:

* ``"lockstep"`` -- both aircraft were overridden towards a slower code in the window
  (the mechanism by which Algorithm 1 makes a crossing pair decelerate together);
* ``"infeasible"`` -- a decision of either aircraft had no code meeting the condition (the
  fallback decided);
* ``"vetoed"`` -- an override changed a manoeuvre of either aircraft;
* ``"none"`` -- the filter never intervened in the window;
* ``"no filter"`` -- the stack has no action stage.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uas_sep_env.constants import MIN_SPEED_MPS

from .encounters import EncounterWindow

__all__ = ["GEOMETRIES", "INVOLVEMENTS", "PARALLEL_DEG", "Classification", "classify"]

GEOMETRIES: tuple[str, ...] = ("crossing", "merge", "in-trail", "head-on")
INVOLVEMENTS: tuple[str, ...] = ("lockstep", "infeasible", "vetoed", "none", "no filter")
PARALLEL_DEG = 20.0
"""Tracks within this angle (deg) count as parallel (in-trail/merge) or opposed (head-on)."""


@dataclass(frozen=True)
class Classification:
    """What one NMAC was.

    Attributes:
        geometry: One of :data:`GEOMETRIES`.
        involvement: One of :data:`INVOLVEMENTS`.
        crossing_angle_deg: Angle between the true tracks at the onset, in [0, 180].
        turning: Either aircraft changed heading by more than 5 deg in the window (a
            waypoint turn).
        overrides: ``(2,)`` overrides of each aircraft in the window.
        first_override_s: Seconds from the first override in the window to the onset (NaN
            without one).
        at_floor: Both aircraft flew at the 7.5 m/s floor at some frame of the window.
    """

    geometry: str
    involvement: str
    crossing_angle_deg: float
    turning: bool
    overrides: tuple[int, int]
    first_override_s: float
    at_floor: bool


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.abs(np.angle(np.exp(1j * (a - b)))))


def classify(window: EncounterWindow, has_filter: bool) -> Classification:
    """Geometry and filter involvement of one NMAC (see the module docstring)."""
    both = window.active.all(0)
    angles = _angle_deg(window.heading_rad[0], window.heading_rad[1])[both]
    onset_angle = float(angles[-1]) if angles.size else math.nan
    if angles.size and onset_angle > 180.0 - PARALLEL_DEG:
        geometry = "head-on"
    elif angles.size and onset_angle < PARALLEL_DEG:
        geometry = "in-trail" if float(angles.max()) < PARALLEL_DEG else "merge"
    else:
        geometry = "crossing"
    turns = [np.ptp(np.unwrap(h[a])) if a.any() else 0.0
             for h, a in zip(window.heading_rad, window.active, strict=True)]
    slower = window.overridden & (window.action < window.nominal_action)
    overrides = window.overridden.sum(1)
    if not has_filter:
        involvement = "no filter"
    elif slower[0].any() and slower[1].any():
        involvement = "lockstep"
    elif window.infeasible.any():
        involvement = "infeasible"
    elif window.overridden.any():
        involvement = "vetoed"
    else:
        involvement = "none"
    overridden_frames = np.nonzero(window.overridden.any(0))[0]
    first = (window.onset_s - float(window.time_s[overridden_frames[0]]) + 1.0
             if overridden_frames.size else math.nan)  # the decision was taken a step earlier
    floor = (window.speed_mps <= MIN_SPEED_MPS + 1e-3) & window.active
    return Classification(geometry=geometry, involvement=involvement, crossing_angle_deg=onset_angle,
                          turning=bool(max(turns) > math.radians(5.0)),
                          overrides=(int(overrides[0]), int(overrides[1])), first_override_s=first,
                          at_floor=bool(floor[0].any() and floor[1].any()))
