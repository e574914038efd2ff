"""The named adapters of the public API (``GNSSDegradation``, ``ObservationFilter``,
``CBFActionFilter``, their vector twins and TorchRL transforms): each is a generic adapter
(:class:`~uas_sep_env.stages.gym.StageWrapper`, ``VectorStageWrapper``, ``StageTransform``)
whose stage is built by name from keyword arguments, so no stage has adapter code of its own.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from .base import Stage
from .registry import make_filter, make_threat

__all__ = ["threat_adapter", "filter_adapter"]


def _build(base: type, stage: Stage, target: Any, kwargs: dict[str, Any], instance: Any) -> None:
    if issubclass(base, gym.utils.RecordConstructorArgs):
        gym.utils.RecordConstructorArgs.__init__(instance, **kwargs)
        instance._args_recorded = True
    if target is None:
        base.__init__(instance, stage)
    else:
        base.__init__(instance, target, stage)


def _split(name: str, args: tuple[Any, ...], params: dict[str, Any], takes_env: bool,
           first: str) -> tuple[Any, Any]:
    """``(env or None, first positional)`` from positional or keyword arguments."""
    args = list(args)
    target = None
    if takes_env:
        target = params.pop("env") if "env" in params else (args.pop(0) if args else None)
        if target is None:
            raise TypeError(f"{name} needs an env to wrap")
    if first in params and not args:
        args.append(params.pop(first))
    if len(args) != 1:
        raise TypeError(f"{name} takes {'env, ' if takes_env else ''}{first} positionally and the "
                        "other parameters by keyword")
    return target, args[0]


def threat_adapter(base: type, name: str, module: str, takes_env: bool, doc: str) -> type:
    """A named subclass of ``base`` whose constructor is ``(env, R, *, model="adversarial",
    **params)`` (``(R, *, ...)`` when ``takes_env`` is false): the threat model ``model`` of
    the registry at intensity ``R``."""
    def __init__(self: Any, *args: Any, model: str = "adversarial", **params: Any) -> None:
        target, R = _split(name, args, params, takes_env, "R")
        stage = make_threat(model, R, **params)
        _build(base, stage, target, {"R": R, "model": model, **params}, self)

    return type(name, (base,), {"__init__": __init__, "__doc__": doc, "__module__": module})


def filter_adapter(base: type, filter_name: str, name: str, module: str, takes_env: bool,
                   doc: str) -> type:
    """A named subclass of ``base`` whose constructor is ``(env, R_max, **params)``
    (``(R_max, **params)`` when ``takes_env`` is false): the registry's filter
    ``filter_name``."""
    def __init__(self: Any, *args: Any, **params: Any) -> None:
        target, R_max = _split(name, args, params, takes_env, "R_max")
        stage = make_filter(filter_name, R_max, **params)
        _build(base, stage, target, {"R_max": R_max, **params}, self)

    return type(name, (base,), {"__init__": __init__, "__doc__": doc, "__module__": module})
