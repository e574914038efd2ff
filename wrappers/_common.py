"""Shared plumbing of the wrappers: the inner layout, space checks and conversions."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from uas_sep_env.layout import ObservationLayout

__all__ = ["inner_layout", "dict_space", "rows_and_active", "with_rows"]


def inner_layout(env: gym.Env) -> tuple[ObservationLayout, int]:
    """The layout of the observations ``env`` returns and its number of flight slots ``N``.

    Reads the nearest ``layout`` attribute down the wrapper stack (a degradation wrapper's
    widened layout, else the base env's) and checks that the observation space is the
    ``UASSep-v0`` Dict space ``observation (N, F)`` Box + ``active`` MultiBinary.

    Raises:
        TypeError: the stack does not produce ``UASSep-v0`` observations.
    """
    try:
        layout = env.get_wrapper_attr("layout")
    except AttributeError as error:
        raise TypeError("the wrapped env must be UASSep-v0 (or a wrapper of it) exposing an "
                        "ObservationLayout as `layout`") from error
    if not isinstance(layout, ObservationLayout):
        raise TypeError(f"env.layout must be an ObservationLayout, got {type(layout).__name__}")
    space = env.observation_space
    if not (isinstance(space, spaces.Dict) and isinstance(space.get("observation"), spaces.Box)
            and "active" in space.spaces):
        raise TypeError("the wrapped env must return UASSep-v0 Dict observations "
                        f"{{'observation': Box(N, F), 'active': MultiBinary(N)}}, got {space}")
    box = space["observation"]
    if len(box.shape) != 2 or box.shape[1] != layout.size:
        raise TypeError(f"observation Box must have shape (N, {layout.size}), got {box.shape}")
    return layout, int(box.shape[0])


def dict_space(env: gym.Env, layout: ObservationLayout, n: int) -> spaces.Dict:
    """The inner Dict space with the ``observation`` Box bounds taken from ``layout``."""
    low, high = layout.bounds()
    return spaces.Dict({
        "observation": spaces.Box(np.tile(low, (n, 1)), np.tile(high, (n, 1)), dtype=np.float32),
        "active": env.observation_space["active"],
    })


def rows_and_active(observation: dict[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
    """Torch views ``(N, F)`` float rows and ``(N,)`` bool mask of a Dict observation."""
    rows = torch.from_numpy(np.ascontiguousarray(observation["observation"]))
    active = torch.from_numpy(np.asarray(observation["active"]).astype(bool))
    return rows, active


def with_rows(observation: dict[str, Any], rows: torch.Tensor) -> dict[str, Any]:
    """A copy of the Dict observation with new float32 rows."""
    out = dict(observation)
    out["observation"] = rows.numpy().astype(np.float32, copy=False)
    return out
