"""Gathered pairs handed from one fused kernel call to the next along a chain of stages.

A fused pair kernel starts by gathering the valid pairs' columns out of the rows and taking
``cos``/``sin`` of both headings (:mod:`uas_sep_env.filters.fused`). While the hand-off is
open (:func:`accept_offers`), a kernel that writes rows with the simulator's slot index
leaves the gathered pairs of its output -- their columns as it wrote them; the headings,
which none of these writers changes, with their cosines and sines -- and a kernel that only
read the rows it gathered leaves those. The next fused call on the *same* rows and index (or
on a fresh copy of them) takes them instead of gathering. That is valid only while nothing
else writes those rows, so only the stage adapters open the hand-off, around one stage call
at a time, and drop the offer (:func:`forget_pairs`) whenever the rows may have changed
outside a kernel (:mod:`uas_sep_env.stages._chain`). Closed (the default), kernels neither
offer nor take pairs. The state is per thread.
"""

from __future__ import annotations

import threading
from typing import Any, NamedTuple

import numpy as np
import torch

from .pairs import PairList, SlotIndex

__all__ = ["accept_offers", "forget_pairs", "pairs_offered", "offering", "offer", "offered", "taken"]


class _Offer(NamedTuple):
    """Gathered ``pairs`` that describe ``rows`` (whose ``columns`` positions they were read
    at) under slot index ``index``; ``rows`` is held so its memory cannot pass to another
    tensor while the offer stands."""

    index: SlotIndex
    rows: torch.Tensor
    columns: np.ndarray
    pairs: Any


class _State(threading.local):
    def __init__(self) -> None:
        self.offer: _Offer | None = None
        self.offers = 0
        self.accepting = False


_STATE = _State()


def accept_offers(accepting: bool) -> None:
    """Open (``True``) or close the hand-off (module docstring)."""
    _STATE.accepting = bool(accepting)


def forget_pairs() -> None:
    """Drop the pairs offered to the next call: it gathers its own."""
    _STATE.offer = None


def pairs_offered() -> int:
    """How many offers kernels of this thread have made (compare before and after a stage
    call to learn whether it made one)."""
    return _STATE.offers


def offering(pairs: PairList | None, index: SlotIndex | None) -> bool:
    """Whether a kernel call leaves pairs: the hand-off is open and the call works from the
    simulator's slot index (not from a caller's pair list)."""
    return _STATE.accepting and pairs is None and index is not None


def offer(index: SlotIndex, rows: torch.Tensor, columns: np.ndarray, pairs: Any) -> None:
    """Leave ``pairs``, which describe ``rows`` as they are now, to the next call."""
    _STATE.offer = _Offer(index, rows, columns, pairs)
    _STATE.offers += 1


def _same_rows(a: torch.Tensor, b: torch.Tensor | None) -> bool:
    """``b`` is contiguous and views exactly ``a``'s elements."""
    return (b is not None and b.data_ptr() == a.data_ptr() and b.numel() == a.numel() and b.dtype == a.dtype
            and b.is_contiguous())


def taken(rows: torch.Tensor, index: SlotIndex | None, columns: np.ndarray,
          copy_of: torch.Tensor | None = None) -> Any | None:
    """The offered pairs if the hand-off is open and they describe exactly ``rows`` -- or the
    rows ``copy_of`` that ``rows`` were just copied from -- under the same slot index and
    column positions; else ``None``."""
    current = _STATE.offer
    if current is None or not _STATE.accepting or index is None or current.index is not index:
        return None
    if not (_same_rows(current.rows, rows) or _same_rows(current.rows, copy_of)):
        return None
    same_columns = columns is current.columns or np.array_equal(columns, current.columns)
    return current.pairs if same_columns else None


def offered() -> Any | None:
    """The pairs currently offered (``None`` if none)."""
    return None if _STATE.offer is None else _STATE.offer.pairs
