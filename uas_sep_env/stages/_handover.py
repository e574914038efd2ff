"""A Gymnasium stage adapter handing its stage to the simulator under it, once, when it is built.

A stage wrapper (single or vector) whose env is the ``UASSep-v0`` env itself, or reaches it
through Gymnasium's pass-through wrappers (:data:`PASS_THROUGH`) and stage wrappers that handed
their stages already, hands its stage to that env (``env.hand_stages``): the simulator's plan
then runs it (:mod:`uas_sep_env.stages.plan`) and the env returns its output, as a VMAS sensor
given to the world. Anything else between (a user's wrapper) keeps the wrapper post hoc: it runs
its stage in torch on the rows it receives. The env the stage was handed to returns the stack's
output from then on: build each wrapper stack on an env of its own.
"""

from __future__ import annotations

from typing import Any

from ._env_context import PASS_THROUGH
from .base import Stage

__all__ = ["hand_over"]


def _passes_rows(env: Any) -> bool:
    return type(env).__module__.split(".")[0] == "gymnasium" and type(env).__name__ in PASS_THROUGH


def hand_over(env: Any, stage: Stage, adapter: type) -> Any | None:
    """Hand ``stage`` to the simulator adapter under ``env`` if only pass-through wrappers and
    handed stage adapters (instances of ``adapter`` with a ``plan``) lie between; returns the
    simulator's plan, or ``None`` (the stage runs post hoc).

    Raises:
        ValueError: the env under ``env`` already runs stages handed by another wrapper stack.
    """
    layer, below = env, []
    for _ in range(64):
        if isinstance(layer, adapter):
            if layer.plan is None:
                return None
            below.append(layer.stage)
        elif callable(getattr(layer, "hand_stages", None)) and getattr(layer, "airspace", None) is not None:
            break
        elif not _passes_rows(layer):
            return None
        layer = getattr(layer, "env", None)
        if layer is None:
            return None
    else:
        return None
    plan = layer.airspace.stages
    handed = () if plan is None else plan.handed
    below.reverse()
    if len(below) != len(handed) or any(a is not b for a, b in zip(below, handed, strict=True)):
        names = ", ".join(type(s).__name__ for s in handed)
        raise ValueError(f"this UASSep env already runs the stages another wrapper stack handed it ({names}); "
                         "build each wrapper stack on an env of its own")
    return layer.hand_stages([*below, stage])
