"""A threat model and safety filters as one value: :class:`StageStack`.

The command line (``uas-sep evaluate``, ``benchmark``, ``render``, ``demo``) and the
leaderboard protocol describe a setting as "threat ``model`` at intensity ``R``, then filter
``name`` with bound ``R_max``"; this frozen dataclass holds that and builds the stages, the
TorchRL transforms or the Gymnasium wrappers of it from the registry, so no caller spells the
construction twice.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from uas_sep_env.bounds import PAPER_BOUNDS, GNSSBounds
from uas_sep_env.validation import check_unit_interval

from .base import Stage
from .registry import make_filter, make_threat, stage_class

__all__ = ["StageStack", "NO_FILTER"]

NO_FILTER = "none"
"""The filter name meaning "no safety filter"."""


@dataclass(frozen=True)
class StageStack:
    """Degradation innermost, then an optional safety filter.

    Args:
        threat: Registered threat-model name, or ``None`` for nominal observations.
        R: Its intensity in [0, 1] (ignored without a threat).
        filter: Registered filter name (``"observation"``, ``"action"``, ...) or ``"none"``.
        R_max: The filter's assumed bound in [0, 1].
        bounds: ``kappa`` shared by the threat and the filter.
        threat_params: Other keyword arguments of the threat model.
        filter_params: Other keyword arguments of the filter (``alpha_s``, ``gamma``,
            ``solver``, ...).
    """

    threat: str | None = None
    R: float = 0.0
    filter: str = NO_FILTER
    R_max: float = 0.7
    bounds: GNSSBounds = PAPER_BOUNDS
    threat_params: dict[str, Any] = field(default_factory=dict)
    filter_params: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_unit_interval(self.R, "R")
        check_unit_interval(self.R_max, "R_max")
        object.__setattr__(self, "bounds", GNSSBounds.coerce(self.bounds))
        if self.threat is not None:
            stage_class(self.threat, "threat")  # unknown names fail here, with the choices
        if self.filter != NO_FILTER:
            cls = stage_class(self.filter)
            if cls.role == "threat":
                raise ValueError(f"filter {self.filter!r} is a threat model, not a filter")
        self.stages()  # every parameter is validated now, not at the first episode

    def stages(self) -> list[Stage]:
        """Fresh stage objects, innermost first."""
        out: list[Stage] = []
        if self.threat is not None:
            out.append(make_threat(self.threat, self.R, bounds=self.bounds, **self.threat_params))
        if self.filter != NO_FILTER:
            out.append(make_filter(self.filter, self.R_max, bounds=self.bounds, **self.filter_params))
        return out

    def transforms(self) -> list[Callable[[], Any]]:
        """Zero-argument factories of the TorchRL transforms (for :func:`evaluate`)."""
        from .torchrl import StageTransform

        return [lambda stage=stage: StageTransform(stage) for stage in self.stages()]

    def wrap(self, env: Any) -> Any:
        """The Gymnasium env (single or vector) wrapped in the stages, innermost first."""
        import gymnasium as gym

        from .gym import StageWrapper
        from .vector import VectorStageWrapper

        adapter = VectorStageWrapper if isinstance(env, gym.vector.VectorEnv) else StageWrapper
        for stage in self.stages():
            env = adapter(env, stage)
        return env

    def label(self) -> str:
        """A short human-readable name, e.g. ``"adversarial R=0.5 + observation R_max=0.7"``."""
        threat = "nominal" if self.threat is None else f"{self.threat} R={self.R:g}"
        return threat if self.filter == NO_FILTER else f"{threat} + {self.filter} R_max={self.R_max:g}"
