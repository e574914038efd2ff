"""Boundary checks shared by the adapters: clear errors, never silent clipping."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from uas_sep_env.constants import NUM_ACTIONS

__all__ = ["check_action_codes", "check_unit_interval", "check_positive", "check_nonnegative",
           "check_open_unit_interval", "check_choice"]


def check_action_codes(action: Any, shape: tuple[int, ...], name: str = "action") -> np.ndarray | torch.Tensor:
    """Validate integer action codes in {0, 1, 2} of exactly ``shape``.

    Accepts NumPy arrays, torch tensors and nested sequences of ints. Floating, boolean or
    complex dtypes raise ``TypeError`` (no silent rounding); NaN, wrong shape or codes out
    of range raise ``ValueError``. Returns the array/tensor (not copied when already valid).
    """
    if isinstance(action, torch.Tensor):
        if action.dtype.is_floating_point or action.dtype.is_complex or action.dtype == torch.bool:
            raise TypeError(f"{name} must hold integer codes in {{0, 1, 2}}, got dtype {action.dtype}")
        if tuple(action.shape) != tuple(shape):
            raise ValueError(f"{name} must have shape {tuple(shape)}, got {tuple(action.shape)}")
        if action.numel() and (int(action.min()) < 0 or int(action.max()) >= NUM_ACTIONS):
            raise ValueError(f"{name} codes must be in {{0, 1, 2}} (decelerate, hold, accelerate); "
                             f"got values in [{int(action.min())}, {int(action.max())}]")
        return action
    array = np.asarray(action)
    if array.dtype.kind == "f" and np.isnan(array).any():
        raise ValueError(f"{name} contains NaN; codes must be integers in {{0, 1, 2}}")
    if array.dtype.kind not in "iu":
        raise TypeError(f"{name} must hold integer codes in {{0, 1, 2}}, got dtype {array.dtype}")
    if array.shape != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {array.shape}")
    if array.size and (array.min() < 0 or array.max() >= NUM_ACTIONS):
        raise ValueError(f"{name} codes must be in {{0, 1, 2}} (decelerate, hold, accelerate); "
                         f"got values in [{array.min()}, {array.max()}]")
    return array


def _number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}")
    value = float(value)
    if math.isnan(value):
        raise ValueError(f"{name} must not be NaN")
    return value


def check_unit_interval(value: Any, name: str) -> float:
    """A number in the closed interval [0, 1]."""
    v = _number(value, name)
    if not 0.0 <= v <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {v}")
    return v


def check_open_unit_interval(value: Any, name: str) -> float:
    """A number in the open interval (0, 1)."""
    v = _number(value, name)
    if not 0.0 < v < 1.0:
        raise ValueError(f"{name} must be in the open interval (0, 1), got {v}")
    return v


def check_positive(value: Any, name: str) -> float:
    """A finite number > 0."""
    v = _number(value, name)
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} must be a finite number > 0, got {v}")
    return v


def check_nonnegative(value: Any, name: str) -> float:
    """A finite number >= 0."""
    v = _number(value, name)
    if not (math.isfinite(v) and v >= 0.0):
        raise ValueError(f"{name} must be a finite number >= 0, got {v}")
    return v


def check_choice(value: Any, name: str, choices: tuple[str, ...]) -> str:
    """One of the given names."""
    if not isinstance(value, str):
        raise TypeError(f"{name} must be a string, one of {choices}, got {value!r}")
    if value not in choices:
        raise ValueError(f"unknown {name} {value!r}; choose one of {choices}")
    return value
