"""A stage's sensing form (threat or filter), or another value derived from its parameters,
rebuilt only when one of them changed."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import torch

from uas_sep_env.filters.params import Parameter, parameter_key

from .base import Stage

__all__ = ["cached_form"]

Form = TypeVar("Form")


def cached_form(stage: Stage, slot: str, tensors: tuple[Parameter, ...], settings: tuple[Any, ...],
                num_rows: int, dtype: torch.dtype, build: Callable[[], Form]) -> Form | None:
    """The sensing form kept in ``stage.__dict__[slot]``, built by ``build`` only when a
    parameter changed since the last call: ``tensors`` are its numeric parameters (numbers or
    tensors, a tensor edited in place counts as changed), ``settings`` its other ones (bounds,
    adversary, salt). ``None`` when a parameter requires a gradient or lives off the CPU (the
    torch path carries those)."""
    if any(isinstance(p, torch.Tensor) and (p.requires_grad or not p.is_cpu) for p in tensors):
        return None
    key = (parameter_key(*tensors, *settings), num_rows, dtype)
    cached = stage.__dict__.get(slot)
    if cached is not None and cached[0] == key:
        return cached[1]
    form = build()
    stage.__dict__[slot] = (key, form, tensors)  # holds the tensors keyed by id
    return form
