"""When a stage call may take the pairs the previous stage's kernel left for it.

A fused kernel that writes its output rows can leave their gathered pairs for the next fused
call on the same rows (:mod:`uas_sep_env.filters.handoff`), which then skips the
gather and the trigonometry. The adapters allow that only along an unbroken chain of stages
of one step, one stage call at a time: :func:`link` opens the hand-off around the call,
first dropping any offer unless the rows come straight from another stage adapter, and
afterwards drops the offer unless this very call made it and the stage's class vouches that
its output is what its kernel wrote (``offers_pairs``). Action stages never write the rows,
so an offer stays valid past them.
"""

from __future__ import annotations

from uas_sep_env.filters.handoff import accept_offers, forget_pairs, pairs_offered

from .base import ActionStage, Stage

__all__ = ["link"]


class link:  # noqa: N801 - used as a context manager, like contextlib's
    """Around one observation-time call of ``stage`` (``with link(stage, adjacent): ...``);
    ``adjacent``: its rows come unchanged from the stage adapter just inside (nothing
    foreign in between). A class rather than a generator: it runs on every step."""

    __slots__ = ("stage", "mark")

    def __init__(self, stage: Stage, adjacent: bool) -> None:
        if not adjacent:
            forget_pairs()
        self.stage = stage
        self.mark = pairs_offered()

    def __enter__(self) -> None:
        accept_offers(True)

    def __exit__(self, kind: object, error: object, trace: object) -> None:
        accept_offers(False)
        stage = self.stage
        kept = kind is None and (isinstance(stage, ActionStage) or (
            pairs_offered() != self.mark and type(stage).__dict__.get("offers_pairs", False)))
        if not kept:
            forget_pairs()
