"""Validation and broadcasting of filter parameters that may differ per batch row.

Every rate and weight of the filters (``R``, ``R_max``, ``alpha_s``, ``gamma``) is either a
Python number shared by the whole batch or a tensor of the batch shape ``(...)`` of the
observation ``(..., N, F)`` (for a TorchRL batch of ``B`` rows: shape ``(B,)``), so that
different rows of one batched sweep can run different configurations.

Validation happens once, where a filter object, wrapper or transform is built
(:func:`check_parameter`); the per-step math only broadcasts (:func:`flat_parameter`), so a
CUDA step never synchronises on a range check.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from uas_sep_env.validation import (
    check_nonnegative,
    check_open_unit_interval,
    check_positive,
    check_unit_interval,
)

__all__ = ["Parameter", "check_parameter", "flat_parameter", "for_pairs", "for_rows", "parameter_key",
           "parameter_max"]

Parameter = float | torch.Tensor
"""A number, or a tensor broadcastable to the batch shape of the observations."""

_SCALAR_CHECKS: dict[str, Callable[[Any, str], float]] = {
    "unit": check_unit_interval,
    "open_unit": check_open_unit_interval,
    "positive": check_positive,
    "nonnegative": check_nonnegative,
}
_RANGE_TEXT = {
    "unit": "in [0, 1]",
    "open_unit": "in the open interval (0, 1)",
    "positive": "finite and > 0",
    "nonnegative": "finite and >= 0",
}


def _in_range(values: torch.Tensor, kind: str) -> bool:
    if kind == "unit":
        return bool(((values >= 0) & (values <= 1)).all())
    if kind == "open_unit":
        return bool(((values > 0) & (values < 1)).all())
    finite = bool(torch.isfinite(values).all())
    if kind == "positive":
        return finite and bool((values > 0).all())
    return finite and bool((values >= 0).all())


def check_parameter(value: Any, name: str, kind: str) -> Parameter:
    """Validate a number or a per-row tensor against the range ``kind``.

    Args:
        value: A real number, or a real tensor / NumPy array with at most one dimension
            (one value per batch row).
        name: Parameter name for the error message.
        kind: ``"unit"`` ([0, 1]), ``"open_unit"`` ((0, 1)), ``"positive"`` (> 0) or
            ``"nonnegative"`` (>= 0).

    Returns:
        A ``float``, or a floating ``torch.Tensor`` (0-d or 1-d) holding the values.

    Raises:
        TypeError: not a real number or a real tensor.
        ValueError: a value outside the range, NaN, or a tensor with more than one dimension.
    """
    if kind not in _SCALAR_CHECKS:
        raise ValueError(f"unknown parameter kind {kind!r}")
    if isinstance(value, np.ndarray):
        value = torch.from_numpy(value)
    if isinstance(value, torch.Tensor):
        if value.dtype == torch.bool or value.is_complex():
            raise TypeError(f"{name} must be a real tensor, got dtype {value.dtype}")
        if value.ndim > 1:
            raise ValueError(f"{name} must be a number or a 1-d tensor of per-row values, "
                             f"got shape {tuple(value.shape)}")
        values = value if value.dtype.is_floating_point else value.to(torch.get_default_dtype())
        if values.numel() == 0:
            raise ValueError(f"{name} must not be empty")
        if bool(torch.isnan(values).any()) or not _in_range(values, kind):
            raise ValueError(f"{name} must be {_RANGE_TEXT[kind]}, got values in "
                             f"[{float(values.min())}, {float(values.max())}]")
        return values
    return _SCALAR_CHECKS[kind](value, name)


def parameter_max(value: Parameter) -> float:
    """The largest value of a parameter (for bounds that must hold for every row)."""
    if isinstance(value, torch.Tensor):
        return float(value.max())
    return float(value)


def flat_parameter(value: Parameter, batch_shape: torch.Size, like: torch.Tensor,
                   name: str = "parameter") -> Parameter:
    """A parameter as a number, a 0-d tensor, or a ``(prod(batch_shape),)`` tensor over the
    flattened batch (dtype and device of ``like``).

    Raises:
        ValueError: a tensor that does not broadcast to ``batch_shape``.
    """
    if not isinstance(value, torch.Tensor):
        return value
    value = value.to(device=like.device, dtype=like.dtype)
    if value.ndim == 0:
        return value
    try:
        shape = torch.broadcast_shapes(value.shape, batch_shape)
    except RuntimeError:
        shape = None
    if shape != batch_shape:
        raise ValueError(f"{name} of shape {tuple(value.shape)} does not broadcast to the batch "
                         f"shape {tuple(batch_shape)} of the observations")
    return value.expand(batch_shape).reshape(-1)


def for_pairs(value: Parameter, group: torch.Tensor) -> Parameter:
    """A flat parameter (:func:`flat_parameter`) per pair, given each pair's batch index."""
    if isinstance(value, torch.Tensor) and value.ndim > 0:
        return value.index_select(0, group)
    return value


def for_rows(value: Parameter, num_aircraft: int) -> Parameter:
    """A flat parameter per observation row (``N`` rows per batch entry)."""
    if isinstance(value, torch.Tensor) and value.ndim > 0:
        return value.repeat_interleave(num_aircraft)
    return value


def parameter_key(*values: Any) -> tuple:
    """A key that changes whenever any of ``values`` may have: the value itself for numbers
    and other immutable values, ``(id, in-place version counter)`` for tensors. For caches of
    values derived from stage parameters, which users may reassign or edit in place between
    steps; the cache must hold the tensors while it keeps the key (so no id is reused)."""
    return tuple(("tensor", id(v), v._version) if isinstance(v, torch.Tensor) else v for v in values)
