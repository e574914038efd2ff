"""The one registry of stage names: threat models and safety filters.

Every place that takes a stage by name -- ``GNSSDegradation(env, R, model=...)``, the TorchRL
transforms, ``uas-sep evaluate --threat/--filter``, sweep files, the shared test battery --
resolves it here, so a new stage needs one file and one :func:`register_stage` line::

    from uas_sep_env.stages import ObservationStage, register_stage

    @register_stage("my_threat", example={"R": 0.5})
    class MyThreat(ObservationStage):
        role = "threat"
        ...

``example`` holds constructor arguments for the shared test battery (``tests/stages``), which
then runs Gymnasium's ``check_env``, TorchRL's ``check_env_specs``, the single == vector ==
transform equality, seeding and bounds checks on the new stage automatically.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar

from uas_sep_env.bounds import GNSSBounds

from .base import ActionStage, ObservationStage, Stage

__all__ = ["StageEntry", "register_stage", "stage_class", "stage_names", "registered_stages",
           "make_threat", "make_filter", "ROLES", "RENAMED_FILTERS", "check_filter_name"]

ROLES: tuple[str, ...] = ("threat", "observation_filter", "action_filter")
"""Stage roles: threat models degrade observations; filters make the policy safer."""

RENAMED_FILTERS: dict[str, str] = {"cbf": "action"}
"""Former filter names, refused everywhere with a pointer to the current name (one name per
filter: the registry, the command line, sweep files and the adapters accept only that)."""

S = TypeVar("S", bound=type[Stage])


@dataclass(frozen=True)
class StageEntry:
    """A registered stage.

    Attributes:
        name: The registry name (``model=`` / ``filter=`` value).
        cls: The stage class.
        example: Constructor arguments exercised by the shared test battery.
        aliases: Deprecated names that still resolve (with a ``DeprecationWarning``).
    """

    name: str
    cls: type[Stage]
    example: Mapping[str, Any] = field(default_factory=dict)
    aliases: tuple[str, ...] = ()

    @property
    def role(self) -> str:
        return self.cls.role

    def build(self, **overrides: Any) -> Stage:
        """An instance from :attr:`example` updated with ``overrides``."""
        return self.cls(**{**self.example, **overrides})


_ENTRIES: dict[str, StageEntry] = {}
_ALIASES: dict[str, str] = {}


def register_stage(name: str, *, example: Mapping[str, Any],
                   aliases: tuple[str, ...] = ()) -> Callable[[S], S]:
    """Class decorator: register a stage under ``name`` (sets ``cls.name``).

    Raises:
        TypeError: not a stage class, or a role other than :data:`ROLES`.
        ValueError: the name (or an alias) is taken by another class.
    """
    def decorate(cls: S) -> S:
        if not (isinstance(cls, type) and issubclass(cls, ObservationStage | ActionStage)):
            raise TypeError(f"{cls!r} is not an ObservationStage or ActionStage subclass")
        if cls.role not in ROLES:
            raise TypeError(f"{cls.__name__}.role must be one of {ROLES}, got {cls.role!r}")
        if issubclass(cls, ActionStage) != (cls.role == "action_filter"):
            raise TypeError(f"{cls.__name__}: action filters are ActionStages, the others ObservationStages")
        for n in (name, *aliases):
            owner = _ENTRIES.get(n) or (_ENTRIES.get(_ALIASES[n]) if n in _ALIASES else None)
            if owner is not None and owner.cls.__qualname__ != cls.__qualname__:
                raise ValueError(f"stage name {n!r} is already registered by {owner.cls.__name__}")
        cls.name = name
        _ENTRIES[name] = StageEntry(name, cls, dict(example), tuple(aliases))
        _ALIASES.update({a: name for a in aliases})
        return cls

    return decorate


def _resolve(name: Any, role: str | None, what: str) -> StageEntry:
    if not isinstance(name, str):
        raise TypeError(f"{what} must be a string, one of {stage_names(role)}, got {name!r}")
    if name in _ALIASES:
        canonical = _ALIASES[name]
        warnings.warn(f"{what} {name!r} is deprecated; use {canonical!r}", DeprecationWarning,
                      stacklevel=4)
        name = canonical
    entry = _ENTRIES.get(name)
    if entry is None or (role is not None and entry.role != role):
        raise ValueError(f"unknown {what} {name!r}; choose one of {stage_names(role)}")
    return entry


def stage_class(name: str, role: str | None = None) -> type[Stage]:
    """The class registered as ``name`` (deprecated aliases warn; unknown names raise a
    ``ValueError`` listing the choices)."""
    return _resolve(name, role, "stage").cls


def stage_names(role: str | None = None) -> tuple[str, ...]:
    """Registered names (of one role), in registration order."""
    return tuple(n for n, e in _ENTRIES.items() if role is None or e.role == role)


def registered_stages(role: str | None = None) -> tuple[StageEntry, ...]:
    """Registered entries (of one role), in registration order."""
    return tuple(e for e in _ENTRIES.values() if role is None or e.role == role)


def _legacy_bounds(params: dict[str, Any]) -> dict[str, Any]:
    """Fold the deprecated ``kappa_pos_m`` / ``kappa_speed_mps`` keywords into ``bounds``."""
    legacy = {k: params.pop(k) for k in ("kappa_pos_m", "kappa_speed_mps") if k in params}
    if legacy:
        warnings.warn("kappa_pos_m / kappa_speed_mps keywords are deprecated; pass "
                      "bounds=GNSSBounds(kappa_pos_m=..., kappa_speed_mps=...)",
                      DeprecationWarning, stacklevel=4)
        base = GNSSBounds.coerce(params.get("bounds", GNSSBounds()))
        params["bounds"] = GNSSBounds(**{**base.to_dict(), **legacy})
    return params


def make_threat(model: str, R: Any, **params: Any) -> ObservationStage:
    """The threat-model stage ``model`` at intensity ``R`` (other parameters by keyword)."""
    entry = _resolve(model, "threat", "model")
    stage = entry.cls(R, **_legacy_bounds(dict(params)))
    assert isinstance(stage, ObservationStage)
    return stage


def check_filter_name(name: Any) -> None:
    """Refuse a name that is neither a filter nor a threat model (a threat model is refused by
    the caller, with its own message); the message lists the filters only, and names the
    current name of a former one (:data:`RENAMED_FILTERS`)."""
    filters = stage_names("observation_filter") + stage_names("action_filter")
    if isinstance(name, str) and name not in filters and (name in RENAMED_FILTERS or name not in _ENTRIES):
        renamed = f" ({name!r} was renamed {RENAMED_FILTERS[name]!r})" if name in RENAMED_FILTERS else ""
        raise ValueError(f"unknown filter {name!r}; choose one of {filters}{renamed}")


def make_filter(name: str, R_max: Any, **params: Any) -> Stage:
    """The safety-filter stage ``name`` (``"observation"``, ``"action"``, ...) with bound
    ``R_max`` (other parameters by keyword)."""
    check_filter_name(name)
    entry = _resolve(name, None, "filter")
    if entry.role == "threat":
        raise ValueError(f"{name!r} is a threat model, not a filter; filters: "
                         f"{stage_names('observation_filter') + stage_names('action_filter')}")
    return entry.cls(R_max, **_legacy_bounds(dict(params)))
