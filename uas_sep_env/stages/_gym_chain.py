"""The Gymnasium stage wrappers' part in a chain of stages run inside the sensing pass (single
and vector wrappers alike; :mod:`uas_sep_env.stages._in_sensing`).

A stage wrapper directly on the simulator plans, around each call into the env (step or
reset), the chain of its stage's threat and the safety filters of the stage wrappers that wrap
it unbroken (:func:`~uas_sep_env.stages._in_sensing.arm_chain`). Each wrapper of the chain then
takes its output from the pass when every row carries the plan (an action filter keeps the
pass's assessment for its next decision); otherwise the chain's first hands the truth's rows
back and every stage runs post hoc, as if nothing had run in the pass. A Gymnasium wrapper
holds the env it wraps, not the one wrapping it, so each stage wrapper tells the stage wrapper
it wraps that it is calling it, for the duration of the call: the chain is the call's own
path (a wrapper wrapped by two others joins only the chain of the one calling it).
"""

from __future__ import annotations

from typing import Any

import torch

from uas_sep_env.sensing_filter import SensingPlan
from uas_sep_env.sensing_threat import SensingThreat

from . import _in_sensing as in_sensing

__all__ = ["ChainMember", "armed_call"]


class ChainMember:
    """Mixin of the Gymnasium stage wrappers (which set ``env``, ``stage``, ``_airspace`` and
    ``_on_simulator``)."""

    _armed: in_sensing.Armed | None = None
    _caller: ChainMember | None = None  # the stage wrapper calling this one, during its call
    _plan: SensingPlan | None = None

    def _keep(self, **values: Any) -> None:
        """Set plain attributes (the chain's bookkeeping) without the wrappers' attribute hooks."""
        self.__dict__.update(values)

    def _outside(self) -> ChainMember | None:
        """The stage wrapper that wraps this one directly and is calling it now, if any."""
        caller = self._caller
        return caller if caller is not None and getattr(caller, "env", None) is self else None

    def _arm_chain(self) -> bool:
        """As the stage wrapper on the simulator, arm the chain for the next call into the env;
        whether a plan was set (then :func:`armed_call` clears it after the call)."""
        if not self._on_simulator or self._airspace is None:  # type: ignore[attr-defined]
            return False
        if in_sensing.checks_pending(self.env):  # type: ignore[attr-defined]
            return False
        plan = in_sensing.arm_chain(self, self._airspace, ChainMember._outside, self._plan)  # type: ignore[attr-defined]
        if plan is None:
            return False
        self._keep(_plan=plan)
        return True

    def _after_call(self) -> tuple[in_sensing.Armed | None, torch.Tensor | None, SensingThreat | None]:
        """After the call into the env: this wrapper's place taken (once) and read by
        :func:`~uas_sep_env.stages._in_sensing.after_pass`."""
        armed = self._armed
        if armed is not None:
            self._keep(_armed=None)
        return in_sensing.after_pass(armed, self._airspace)  # type: ignore[attr-defined]


class armed_call:  # noqa: N801 - a context manager, like contextlib's
    """``with armed_call(wrapper): wrapper.env.step(...)``: around ``wrapper``'s call into the
    env it wraps, that env (a stage wrapper) knows its caller, and the stage wrapper on the
    simulator plans the chain (nothing else happens for other wrappers)."""

    __slots__ = ("wrapper", "inner", "applies")

    def __init__(self, wrapper: ChainMember) -> None:
        inner = getattr(wrapper, "env", None)
        self.wrapper, self.inner, self.applies = wrapper, inner if isinstance(inner, ChainMember) else None, False

    def __enter__(self) -> None:
        if self.inner is not None:
            self.inner._keep(_caller=self.wrapper)
        self.applies = self.wrapper._arm_chain()

    def __exit__(self, kind: object, error: object, trace: object) -> None:
        if self.inner is not None:
            self.inner._keep(_caller=None)
        if self.applies:
            self.wrapper._airspace.sense_under(None)  # type: ignore[attr-defined]
