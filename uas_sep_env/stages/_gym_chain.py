"""The Gymnasium stage wrappers' part in a chain of stages run inside the sensing pass (single
and vector wrappers alike; :mod:`uas_sep_env.stages._in_sensing`).

A stage wrapper directly on the simulator plans, around each call into the env (step or
reset), the chain of its stage's threat and the safety filters of the stage wrappers that wrap
it unbroken (:func:`~uas_sep_env.stages._in_sensing.arm_chain`). Each wrapper of the chain then
takes its output from the pass when every row carries the plan (an action filter keeps the
pass's assessment for its next decision); otherwise the chain's first hands the truth's rows
back and every stage runs post hoc, as if nothing had run in the pass. A Gymnasium wrapper
holds the env it wraps, not the one wrapping it, so each stage wrapper registers itself (a
weak reference) with the stage wrapper it wraps.
"""

from __future__ import annotations

import weakref
from typing import Any

from uas_sep_env.sensing_filter import SensingPlan

from . import _in_sensing as in_sensing

__all__ = ["ChainMember", "armed_call"]


class ChainMember:
    """Mixin of the Gymnasium stage wrappers (which set ``env``, ``stage``, ``_airspace`` and
    ``_on_simulator``)."""

    _armed: in_sensing.Armed | None = None
    _outer_ref: weakref.ReferenceType[ChainMember] | None = None
    _plan: SensingPlan | None = None

    def _keep(self, **values: Any) -> None:
        """Set plain attributes (the chain's bookkeeping) without the wrappers' attribute hooks."""
        self.__dict__.update(values)

    def _wrap_member(self, inner: Any) -> None:
        """Register with ``inner`` (the env this wrapper wraps) when it is a stage wrapper."""
        if isinstance(inner, ChainMember):
            inner._keep(_outer_ref=weakref.ref(self))

    def _outside(self) -> ChainMember | None:
        """The stage wrapper that wraps this one directly, if any (still alive)."""
        ref = self._outer_ref
        outer = ref() if ref is not None else None
        return outer if outer is not None and getattr(outer, "env", None) is self else None

    def _arm_chain(self) -> bool:
        """As the stage wrapper on the simulator, arm the chain for the next call into the env;
        whether a plan was set (then :func:`armed_call` clears it after the call)."""
        if not self._on_simulator or self._airspace is None:  # type: ignore[attr-defined]
            return False
        plan = in_sensing.arm_chain(self, self._airspace, ChainMember._outside, self._plan)  # type: ignore[attr-defined]
        if plan is None:
            return False
        self._keep(_plan=plan)
        return True

    def _take_armed(self) -> in_sensing.Armed | None:
        """This wrapper's place in the plan the last call sensed under (once; ``None`` if none)."""
        armed = self._armed
        if armed is not None:
            self._keep(_armed=None)
        return armed


class armed_call:  # noqa: N801 - a context manager, like contextlib's
    """``with armed_call(wrapper): wrapper.env.step(...)``: the chain planned around the call
    (nothing happens unless ``wrapper`` is the stage wrapper on the simulator)."""

    __slots__ = ("wrapper", "applies")

    def __init__(self, wrapper: ChainMember) -> None:
        self.wrapper, self.applies = wrapper, False

    def __enter__(self) -> None:
        self.applies = self.wrapper._arm_chain()

    def __exit__(self, kind: object, error: object, trace: object) -> None:
        if self.applies:
            self.wrapper._airspace.sense_under(None)  # type: ignore[attr-defined]
