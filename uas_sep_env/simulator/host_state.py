"""State attributes shared between torch code and the fused CPU kernels without conversions.

The simulator's fused step passes NumPy arrays from one numba kernel to the next, while every
other reader (adapters, stages, the torch path, users) sees torch tensors. A conversion costs
about a microsecond either way (``Tensor.numpy()``, ``torch.from_numpy``), and a single-env
step touches some twenty state arrays, so converting eagerly would cost more than the
kernels' arithmetic. A :class:`HostBacked` attribute keeps whichever side was written last and
makes the other on first use, sharing memory (CPU only; on other devices it holds the tensor
as a plain attribute would).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

__all__ = ["HostBacked", "assign", "host_array", "host_arrays", "set_host_array", "set_host_arrays", "tensor_of",
           "picklable_state"]

_ARRAY_PREFIX = "_host_array_"


class HostBacked:
    """A data descriptor for a tensor attribute with a lazily made NumPy view.

    Reading gives the tensor (made from the array on first read after
    :func:`set_host_array`); assigning a tensor drops the cached array. Writing into the
    tensor in place is seen by the array and the other way round (shared memory).
    """

    __slots__ = ("name", "array_key")

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name
        self.array_key = _ARRAY_PREFIX + name

    def __get__(self, obj: Any, objtype: type | None = None) -> Any:
        if obj is None:
            return self
        state = obj.__dict__
        try:
            tensor = state[self.name]
        except KeyError:  # not set yet: what a plain attribute raises (hasattr, getattr default)
            raise AttributeError(f"{type(obj).__name__!r} object has no attribute {self.name!r}") from None
        if tensor is None:
            tensor = state[self.name] = tensor_of(state[self.array_key])
        return tensor

    def __set__(self, obj: Any, value: torch.Tensor) -> None:
        state = obj.__dict__
        state[self.name] = value
        state[self.array_key] = None


def picklable_state(state: dict[str, Any]) -> dict[str, Any]:
    """A copy of an object's ``__dict__`` for pickling: each :class:`HostBacked` attribute kept
    on one side only (its tensor where it has one, else its array), since pickling both would
    unpickle two copies that no longer share memory (the kernels would advance one and the
    readers see the other)."""
    out = dict(state)
    for key in state:
        if key.startswith(_ARRAY_PREFIX) and out.get(key[len(_ARRAY_PREFIX):]) is not None:
            out[key] = None
    return out


def tensor_of(array: np.ndarray) -> torch.Tensor:
    """``torch.from_numpy(array)``, except that an array that is the leading part of a 1-D
    array one element longer (the simulator's observation rows and their spare element,
    :func:`uas_sep_env.filters.pairs.has_spare`) becomes a view of a tensor on that whole
    storage, so the spare element stays visible to torch."""
    base = array.base
    if (isinstance(base, np.ndarray) and base.ndim == 1 and base.size == array.size + 1
            and array.flags.c_contiguous and array.ctypes.data == base.ctypes.data):
        return torch.from_numpy(base)[:array.size].view(array.shape)
    return torch.from_numpy(array)


def host_array(obj: Any, name: str) -> np.ndarray:
    """The NumPy array of ``obj``'s :class:`HostBacked` CPU attribute ``name`` (a view
    sharing the tensor's memory, made on first use)."""
    state = obj.__dict__
    array = state[_ARRAY_PREFIX + name]
    if array is None:
        array = state[_ARRAY_PREFIX + name] = state[name].numpy()
    return array


def set_host_array(obj: Any, name: str, array: np.ndarray) -> None:
    """Make ``array`` the value of ``obj``'s :class:`HostBacked` attribute ``name``; its
    tensor is made when first read."""
    state = obj.__dict__
    state[name] = None
    state[_ARRAY_PREFIX + name] = array


def host_arrays(obj: Any, names: tuple[str, ...]) -> list[np.ndarray]:
    """:func:`host_array` of each of ``names``, in order."""
    return [host_array(obj, name) for name in names]


def set_host_arrays(obj: Any, arrays: dict[str, np.ndarray]) -> None:
    """:func:`set_host_array` for each ``name: array`` of ``arrays``."""
    for name, array in arrays.items():
        set_host_array(obj, name, array)


def assign(obj: Any, name: str, value: torch.Tensor | np.ndarray) -> None:
    """Set ``obj``'s :class:`HostBacked` attribute ``name`` to a tensor or (via
    :func:`set_host_array`) an array."""
    if isinstance(value, np.ndarray):
        set_host_array(obj, name, value)
    else:
        setattr(obj, name, value)
