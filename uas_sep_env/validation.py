"""Boundary checks shared by the adapters: clear errors, never silent clipping.

Numbers are Python or NumPy scalars (``int``, ``float``, ``np.integer``, ``np.floating``);
booleans (``bool``, ``np.bool_``) are never numbers. Every check returns a plain Python
``int`` / ``float`` and raises ``TypeError`` for a value of the wrong type and ``ValueError``
(naming the parameter, the value and the allowed range) for one out of range, NaN included.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from uas_sep_env.constants import NUM_ACTIONS

__all__ = ["check_action_codes", "check_unit_interval", "check_positive", "check_nonnegative",
           "check_open_unit_interval", "check_choice", "check_int", "check_number", "is_int", "is_real",
           "MAX_SEED", "check_device", "DEVICE_TYPES"]

MAX_SEED: int = 2**32 - 1
"""Largest traffic seed: torch's CPU generator keeps only 32 bits of a seed, so larger seeds
would replay smaller ones; the simulator refuses them (:func:`uas_sep_env.simulator.core.check_seed`)."""


_UNSIGNED = {size: np.dtype(f"u{size}") for size in (1, 2, 4, 8)}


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
    # One pass: as unsigned integers of the same width, negative codes wrap to huge values.
    unsigned = array if array.dtype.kind == "u" else array.view(_UNSIGNED[array.dtype.itemsize])
    if array.size and unsigned.max() >= NUM_ACTIONS:
        raise ValueError(f"{name} codes must be in {{0, 1, 2}} (decelerate, hold, accelerate); "
                         f"got values in [{array.min()}, {array.max()}]")
    return array


def is_int(value: Any) -> bool:
    """``value`` is a Python or NumPy integer, not a boolean."""
    return isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)


def is_real(value: Any) -> bool:
    """``value`` is a Python or NumPy integer or float, not a boolean."""
    return is_int(value) or isinstance(value, float | np.floating)


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:40] + f"... ({len(text)} characters)"


def check_int(value: Any, name: str, low: int | None = None, high: int | None = None) -> int:
    """An integer (Python or NumPy, never a bool) in ``[low, high]`` (``None``: unbounded);
    returned as a Python ``int``."""
    if not is_int(value):
        raise TypeError(f"{name} must be an int, got {type(value).__name__} {_short(value)}")
    value = int(value)
    if (low is not None and value < low) or (high is not None and value > high):
        if low is not None and high is not None:
            allowed = f"an int in [{low}, {high}]"
        else:
            allowed = f">= {low}" if low is not None else f"<= {high}"
        raise ValueError(f"{name} must be {allowed}, got {_short(value)}")
    return value


def _number(value: Any, name: str) -> float:
    if not is_real(value):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {_short(value)}")
    try:
        value = float(value)
    except OverflowError:  # an int beyond the float range
        raise ValueError(f"{name} must be a finite number, got {_short(value)} (beyond the float range)") from None
    if math.isnan(value):
        raise ValueError(f"{name} must not be NaN")
    return value


def check_number(value: Any, name: str, low: float, high: float, unit: str = "",
                 low_open: bool = False) -> float:
    """A finite number in ``[low, high]`` (``(low, high]`` with ``low_open``), as a float.

    ``unit`` (e.g. ``"m"``) is written after the range in the error message.
    """
    v = _number(value, name)
    if not (math.isfinite(v) and (v > low if low_open else v >= low) and v <= high):
        interval = f"{'(' if low_open else '['}{low:g}, {high:g}]"
        raise ValueError(f"{name} must be in {interval}{' ' + unit if unit else ''}, got {v:g}")
    return v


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


DEVICE_TYPES: tuple[str, ...] = ("cpu", "cuda")
"""Torch device types the simulator runs on."""


def check_device(device: Any, name: str = "device") -> torch.device:
    """A ``torch.device`` the simulator can run on, checked once at construction.

    Accepts ``"cpu"``, ``"cuda"`` / ``"cuda:N"`` (only where CUDA is available and device
    ``N`` exists) and the same as ``torch.device`` objects.

    Raises:
        TypeError: not a string or a ``torch.device`` (``None`` included).
        ValueError: a string torch does not parse, another device type (``"meta"``,
            ``"mps"``, ...), or a CUDA device this machine does not have.
    """
    allowed = "'cpu', or 'cuda' / 'cuda:N' where CUDA is available"
    if not isinstance(device, str | torch.device):
        raise TypeError(f"{name} must be a string or a torch.device ({allowed}), got {_short(device)}")
    try:
        parsed = torch.device(device)
    except (RuntimeError, ValueError):
        raise ValueError(f"{name} {device!r} is not a torch device; use {allowed}") from None
    if parsed.type not in DEVICE_TYPES:
        raise ValueError(f"{name} {device!r} is not supported: the simulator runs on {allowed}")
    if parsed.type == "cuda":
        if not torch.cuda.is_available():
            build = "this torch is a CPU build" if torch.version.cuda is None else "no CUDA GPU is visible"
            raise ValueError(f"{name} {device!r} is not available on this machine ({build}); use 'cpu'")
        count = torch.cuda.device_count()
        if parsed.index is not None and parsed.index >= count:
            raise ValueError(f"{name} {device!r}: this machine has {count} CUDA device(s), cuda:0..cuda:{count - 1}")
    return parsed
