"""What the named adapters of the public API share (``GNSSDegradation``,
``ObservationFilter``, ``CBFActionFilter``, ... in :mod:`uas_sep_env.wrappers`, their vector
twins and TorchRL transforms): each is a plain subclass of a generic adapter
(:class:`~uas_sep_env.stages.gym.StageWrapper`, ``VectorStageWrapper``, ``StageTransform``)
whose ``__init__`` builds its stage by name (:func:`~uas_sep_env.stages.make_threat`,
:func:`~uas_sep_env.stages.make_filter`), so no stage has adapter code of its own.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

__all__ = ["record_arguments"]


def record_arguments(wrapper: gym.utils.RecordConstructorArgs, **arguments: Any) -> None:
    """Record a named Gymnasium wrapper's own constructor arguments in its spec (instead of
    the ``stage`` the generic :class:`~uas_sep_env.stages.gym.StageWrapper` records), so
    ``env.spec`` rebuilds it by name."""
    gym.utils.RecordConstructorArgs.__init__(wrapper, **arguments)
    wrapper._args_recorded = True  # type: ignore[attr-defined]
