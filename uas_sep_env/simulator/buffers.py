"""Per-step output buffers recycled once nobody holds them any more.

The simulator hands out a fresh observation tensor every step and never writes into one it
handed out. A fresh multi-megabyte tensor costs a first touch of each of its pages (the
allocator returns large blocks to the operating system when they are freed), which at
``B = 256`` is a sizeable share of a step. :class:`RecycledBuffers` keeps the last few such
buffers and reuses one only when its storage has no other reference left: no tensor, view,
NumPy array or container of the user's can still see it, so reusing it is unobservable.

The reference count is read with ``torch._C._storage_Use_Count`` (a private torch function,
present since torch 1.x); where it is missing every call allocates, as without the pool.
"""

from __future__ import annotations

import torch

__all__ = ["RecycledBuffers"]

_use_count = getattr(torch._C, "_storage_Use_Count", None)


def _unreferenced(buffer: torch.Tensor) -> bool:
    """Whether only the pool's own tensor refers to ``buffer``'s storage (the temporary
    storage object of this check counts one more)."""
    if _use_count is None:  # pragma: no cover - torch without the private counter
        return False
    return _use_count(buffer.untyped_storage()._cdata) <= 2


class RecycledBuffers:
    """Filled 1-D buffers for per-step outputs, recycled when unreferenced.

    Args:
        keep: How many buffers to keep for reuse (per shape, dtype and device together).
        min_bytes: Smaller buffers are always new (the allocator serves them from memory it
            keeps, so they fault nothing, and the pool's bookkeeping would cost more).
    """

    def __init__(self, keep: int = 4, min_bytes: int = 1 << 16) -> None:
        if isinstance(keep, bool) or not isinstance(keep, int) or keep < 0:
            raise ValueError(f"keep must be an int >= 0, got {keep!r}")
        if isinstance(min_bytes, bool) or not isinstance(min_bytes, int) or min_bytes < 0:
            raise ValueError(f"min_bytes must be an int >= 0, got {min_bytes!r}")
        self.keep = keep
        self.min_bytes = min_bytes
        self._pool: list[torch.Tensor] = []

    def recycles(self, numel: int, dtype: torch.dtype) -> bool:
        """Whether a ``(numel,)`` buffer of ``dtype`` is large enough to be pooled."""
        return numel * dtype.itemsize >= self.min_bytes

    def zeros(self, numel: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
        """A zeroed ``(numel,)`` tensor (see :meth:`full`)."""
        return self.full(numel, 0, dtype, device)

    def full(self, numel: int, value: float, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
        """A ``(numel,)`` tensor filled with ``value``: a kept buffer nobody references any
        more, or a new one (kept for later reuse). Always a view, never the pool's own
        tensor, so holding it counts as a reference."""
        if not self.recycles(numel, dtype):
            return torch.full((numel,), value, dtype=dtype, device=device)
        buffer = self._reusable(numel, dtype, device)
        if buffer is not None:
            return buffer.fill_(value).view(numel)
        return self._kept(torch.full((numel,), value, dtype=dtype, device=device))

    def empty(self, numel: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
        """A ``(numel,)`` tensor whose contents are undefined (the caller writes every
        element), recycled as :meth:`full`'s."""
        if not self.recycles(numel, dtype):
            return torch.empty((numel,), dtype=dtype, device=device)
        buffer = self._reusable(numel, dtype, device)
        if buffer is not None:
            return buffer.view(numel)
        return self._kept(torch.empty((numel,), dtype=dtype, device=device))

    def _reusable(self, numel: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor | None:
        for buffer in self._pool:
            if (buffer.numel() == numel and buffer.dtype == dtype and buffer.device == device
                    and _unreferenced(buffer)):
                return buffer
        return None

    def _kept(self, buffer: torch.Tensor) -> torch.Tensor:
        if self.keep:
            self._pool.append(buffer)
            if len(self._pool) > self.keep:
                self._pool.pop(0)
        return buffer.view(buffer.numel())
