"""A stage as plain data for Gymnasium's ``env.spec`` (``StageWrapper``'s recorded arguments).

``gym.utils.RecordConstructorArgs`` stores a wrapper's constructor arguments in
``env.spec.additional_wrappers``; ``env.spec.to_json()`` and ``gym.make(env.spec)`` need them to
be plain JSON values. So ``StageWrapper(env, stage)`` records ``stage`` as its registry name (or
``"module:Class"`` for an unregistered stage class) and ``arguments`` as the stage's validated
constructor arguments made plain (a :class:`~uas_sep_env.bounds.GNSSBounds` as its dict, a
tensor or array as a list); :func:`stage_from_spec` rebuilds it.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from .base import Stage
from .registry import stage_class, stage_names

__all__ = ["stage_spec", "stage_from_spec"]


def _plain(value: Any) -> Any:
    """``value`` as JSON-able data (what the stages' constructors accept back)."""
    if isinstance(value, torch.Tensor | np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if hasattr(value, "to_dict"):
        return _plain(value.to_dict())
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _plain(dataclasses.asdict(value))
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def stage_spec(stage: Stage) -> dict[str, Any]:
    """``{"stage": name, "arguments": {...}}``: plain keyword arguments of ``StageWrapper``."""
    cls = type(stage)
    registered = cls.name in stage_names() and stage_class(cls.name) is cls
    name = cls.name if registered else f"{cls.__module__}:{cls.__qualname__}"
    return {"stage": name, "arguments": _plain(stage.arguments())}


def stage_from_spec(stage: Stage | str, arguments: Mapping[str, Any] | None) -> Stage:
    """The stage ``StageWrapper(env, stage, arguments)`` wraps: ``stage`` itself (then
    ``arguments`` must be ``None``), or built from a registry name / ``"module:Class"``.

    Raises:
        TypeError: ``stage`` is neither a :class:`Stage` nor a string with an ``arguments``
            mapping, arguments beside a stage object, or ``"module:Class"`` naming something
            that is not a Stage class.
        ValueError: an unknown registry name (the message lists them).
    """
    if isinstance(stage, Stage):
        if arguments is not None:
            raise TypeError("arguments are for a stage given by name; pass the Stage object alone")
        return stage
    if not isinstance(stage, str) or not isinstance(arguments, Mapping):
        raise TypeError(f"stage must be a uas_sep_env.stages.Stage (or a stage name with its arguments=, as "
                        f"env.spec records it), got {stage!r}" + ("" if arguments is None else
                                                                f" with arguments {type(arguments).__name__}"))
    if ":" in stage:
        module, _, qualname = stage.partition(":")
        target: Any = importlib.import_module(module)
        for part in qualname.split("."):
            target = getattr(target, part)
        if not (isinstance(target, type) and issubclass(target, Stage)):
            raise TypeError(f"stage {stage!r} is not a Stage class")
        cls: type[Stage] = target
    else:
        cls = stage_class(stage)
    return cls(**dict(arguments))
