"""When a stage call may take the pairs the previous stage's kernel left for it.

A fused kernel that writes its output rows can leave their gathered pairs for the next fused
call on the same rows (:func:`uas_sep_env.filters.fused.accept_offers`), which then skips the
gather and the trigonometry. The adapters allow that only along an unbroken chain of stages
of one step, one stage call at a time: :func:`link` opens the hand-off around the call,
first dropping any offer unless the rows come straight from another stage adapter, and
afterwards drops the offer unless this very call made it and the stage's class vouches that
its output is what its kernel wrote (``offers_pairs``). Action stages never write the rows,
so an offer stays valid past them.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from uas_sep_env.filters.fused import accept_offers, forget_pairs, pairs_offered

from .base import ActionStage, Stage

__all__ = ["link"]


@contextmanager
def link(stage: Stage, adjacent: bool) -> Iterator[None]:
    """Around one observation-time call of ``stage``; ``adjacent``: its rows come unchanged
    from the stage adapter just inside (nothing foreign in between)."""
    if not adjacent:
        forget_pairs()
    mark = pairs_offered()
    accept_offers(True)
    kept = False
    try:
        yield
        kept = isinstance(stage, ActionStage) or (
            pairs_offered() != mark and type(stage).__dict__.get("offers_pairs", False))
    finally:
        accept_offers(False)
        if not kept:
            forget_pairs()
