"""One aircraft's observation as a per-aircraft policy sees it: a frame, then a frozen scale.

The envs speak physical units in the world frame (:mod:`uas_sep_env.layout`). A policy that
acts on one aircraft's row ``(F,)`` at a time -- the parameter-shared per-aircraft SB3 policy
of :mod:`uas_sep_env.adapters.sb3_agents` -- reads it through two pure functions, applied *after* every
stage (threat models and filters work in the world frame and in metres):

* :func:`to_frame` -- ``"world"`` (the row unchanged) or ``"ownship"``: each intruder's
  relative position and velocity rotated into the own heading's frame (below);
* :class:`ObservationScale` -- a *frozen* per-feature scale (fixed constants in the layout's
  units, unlike ``layout.scale()``, which widens with a stage's margins and the scenario's
  longest route), so a policy trained under one stack and scenario reads the same numbers
  under any other.

:func:`agent_rows` composes them (``to_frame`` then ``/ scale``); :func:`agent_bounds` gives the
bounds the result respects (for an honest ``Box``).

**Ownship frame.** For own heading ``h`` (rad, counter-clockwise from east), own speed ``v``
and an intruder at relative ``(east, north)`` with speed ``v_i`` and heading ``h_i``, the four
intruder columns become::

    rel_east  -> along_m       =  cos h * east + sin h * north      (ahead > 0)
    rel_north -> cross_m       = -sin h * east + cos h * north      (left > 0)
    speed     -> rel_vel_along = v_i cos(h_i - h) - v               (m/s, closing from ahead < 0)
    heading   -> rel_vel_cross = v_i sin(h_i - h)                   (m/s)

``valid`` stays, empty slots stay zeros, and the own block is unchanged (its absolute heading
still names the route). The map is invertible given the own block, so nothing is lost; an MLP
no longer has to learn the geometry once per route direction.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
import torch

from uas_sep_env.constants import MAX_SPEED_MPS
from uas_sep_env.layout import ObservationLayout

__all__ = ["FRAMES", "ObservationScale", "to_frame", "agent_rows", "agent_bounds", "check_frame"]

FRAMES = ("world", "ownship")
"""Observation frames of :func:`to_frame`."""


def check_frame(frame: Any) -> str:
    """``frame`` if it is one of :data:`FRAMES`, else ``ValueError`` naming them."""
    if frame not in FRAMES:
        raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")
    return str(frame)


@dataclass(frozen=True)
class ObservationScale:
    """Fixed divisors per feature, in the layout's units (saved with a trained model).

    Attributes:
        speed_mps: Own and intruder ground speed, and in the ownship frame the relative
            velocity components (m/s); default the speed envelope's top, 36 m/s.
        heading_rad: Own and intruder heading (rad); default pi.
        distance_to_goal_m: Distance left along the own route (m); default 10 km.
        position_m: Relative positions, east/north or along/cross (m); default 750 m, the
            default Remote ID sensing range.
        previous_action: The last speed change in {-1, 0, +1}; default 1.
        valid: The intruder-slot flag; default 1.

    Scaled values are *not* clipped: a degraded position beyond 750 m reads beyond 1.
    """

    speed_mps: float = MAX_SPEED_MPS
    heading_rad: float = math.pi
    distance_to_goal_m: float = 10_000.0
    position_m: float = 750.0
    previous_action: float = 1.0
    valid: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) \
                    or value <= 0:
                raise ValueError(f"ObservationScale.{f.name} must be a finite number > 0, got {value!r}")

    def vector(self, layout: ObservationLayout, frame: str = "world") -> np.ndarray:
        """``(layout.size,)`` float32 divisors of rows in ``frame``, in the layout's column
        order: the intruder ``heading`` column is divided by ``heading_rad`` in the world
        frame and by ``speed_mps`` in the ownship frame (where it holds a velocity)."""
        angle_or_speed = self.heading_rad if check_frame(frame) == "world" else self.speed_mps
        own = {"speed": self.speed_mps, "heading": self.heading_rad,
               "distance_to_goal": self.distance_to_goal_m, "previous_action": self.previous_action}
        intruder = {"rel_east": self.position_m, "rel_north": self.position_m, "speed": self.speed_mps,
                    "heading": angle_or_speed, "valid": self.valid}
        return np.array([own[f.name] for f in layout.own_features]
                        + [intruder[f.name] for f in layout.intruder_features] * layout.num_intruders,
                        dtype=np.float32)

    def to_dict(self) -> dict[str, float]:
        """Plain JSON fields (what a saved model stores)."""
        return {k: float(v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: Any) -> ObservationScale:
        """The inverse of :meth:`to_dict`; unknown or missing keys are a ``ValueError``."""
        names = {f.name for f in fields(cls)}
        if not isinstance(data, dict) or set(data) != names:
            raise ValueError(f"an observation scale must be a dict with exactly the keys {sorted(names)}, "
                             f"got {data!r}")
        return cls(**{k: float(v) for k, v in data.items()})


def to_frame(rows: Any, layout: ObservationLayout, frame: str) -> Any:
    """Rows ``(..., F)`` (NumPy or torch, physical units, world frame) in ``frame`` (module
    docstring); ``"world"`` returns ``rows`` itself, ``"ownship"`` a new array."""
    frame = check_frame(frame)
    if frame == "world":
        return rows
    own, intruders = layout.split(rows)
    lib = torch if isinstance(rows, torch.Tensor) else np
    speed = own[..., layout.own_index("speed")][..., None]
    heading = own[..., layout.own_index("heading")][..., None]
    cos, sin = lib.cos(heading), lib.sin(heading)
    east = intruders[..., layout.intruder_index("rel_east")]
    north = intruders[..., layout.intruder_index("rel_north")]
    v_i = intruders[..., layout.intruder_index("speed")]
    relative_heading = intruders[..., layout.intruder_index("heading")] - heading
    valid = intruders[..., layout.intruder_index("valid")]
    out = intruders.clone() if lib is torch else intruders.copy()
    out[..., layout.intruder_index("rel_east")] = cos * east + sin * north
    out[..., layout.intruder_index("rel_north")] = -sin * east + cos * north
    out[..., layout.intruder_index("speed")] = (v_i * lib.cos(relative_heading) - speed) * valid
    out[..., layout.intruder_index("heading")] = v_i * lib.sin(relative_heading) * valid
    return layout.join(own, out)


def agent_rows(rows: Any, layout: ObservationLayout, frame: str, scale: ObservationScale) -> Any:
    """``to_frame(rows) / scale`` (float32 for NumPy input; torch keeps its dtype)."""
    framed = to_frame(rows, layout, frame)
    divisors = scale.vector(layout, frame)
    if isinstance(framed, torch.Tensor):
        return framed / torch.as_tensor(divisors, dtype=framed.dtype, device=framed.device)
    return (np.asarray(framed, dtype=np.float32) / divisors).astype(np.float32, copy=False)


def agent_bounds(layout: ObservationLayout, frame: str, scale: ObservationScale) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)`` ``(F,)`` float32 bounds of :func:`agent_rows` for rows within ``layout``'s
    bounds (a stage-widened layout gives the widened bounds)."""
    low, high = layout.bounds()
    if check_frame(frame) == "ownship":
        reach = layout.sensing_range_m + layout.position_margin_m
        fastest = MAX_SPEED_MPS + layout.speed_margin_mps
        block = {"rel_east": reach * math.sqrt(2.0), "rel_north": reach * math.sqrt(2.0),
                 "speed": 2.0 * fastest, "heading": fastest}
        for name, bound in block.items():
            column = layout.own_size + layout.intruder_index(name)
            high[column::layout.intruder_size] = bound
            low[column::layout.intruder_size] = -bound
    divisors = scale.vector(layout, frame)
    return (low / divisors).astype(np.float32), (high / divisors).astype(np.float32)
