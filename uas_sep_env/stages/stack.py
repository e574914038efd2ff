"""A threat model and safety filters as one value: :class:`StageStack`.

The command line (``uas-sep evaluate``, ``benchmark``, ``render``, ``demo``) and the
leaderboard protocol describe a setting as "threat ``model`` at intensity ``R``, then filter
``name`` with bound ``R_max``"; this frozen dataclass holds that and builds the stages, the
TorchRL transforms or the Gymnasium wrappers of it from the registry, so no caller spells the
construction twice.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from uas_sep_env.bounds import PAPER_BOUNDS, GNSSBounds
from uas_sep_env.validation import check_unit_interval

from .base import Stage
from .registry import check_filter_name, make_filter, make_threat, stage_class

__all__ = ["StageStack", "NO_FILTER", "FILTER_JOIN", "split_filter"]

NO_FILTER = "none"
"""The filter name meaning "no safety filter"."""

FILTER_JOIN = "+"
"""Joins filter names into one combined filter, e.g. ``"observation+predictive"``."""


def split_filter(name: str) -> tuple[str, ...]:
    """The filter names of ``"a+b"`` (``()`` for ``"none"``)."""
    if not isinstance(name, str):
        raise TypeError(f"filter must be a string such as 'observation' or 'observation+predictive', got {name!r}")
    if name == NO_FILTER:
        return ()
    parts = tuple(p.strip() for p in name.split(FILTER_JOIN))
    if any(not p or p == NO_FILTER for p in parts) or len(set(parts)) != len(parts):
        raise ValueError(f"filter {name!r}: join distinct registered filter names with '+'")
    return parts


def _accepted(cls: type, key: str) -> bool:
    import inspect

    return key in inspect.signature(cls.__init__).parameters


@dataclass(frozen=True)
class StageStack:
    """Degradation innermost, then an optional safety filter.

    Args:
        threat: Registered threat-model name, or ``None`` for nominal observations.
        R: Its intensity in [0, 1] (ignored without a threat).
        filter: Registered filter name (``"observation"``, ``"action"``, ...), ``"none"``, or
            several joined by ``+`` (``"observation+predictive"``): the policy then sees the
            observation filter's worst case and its action is checked by the action filter
            against the degraded observation (action filters sit inside observation filters,
            so no filter widens another's worst case).
        R_max: The filters' assumed bound in [0, 1].
        bounds: ``kappa`` shared by the threat and the filter.
        threat_params: Other keyword arguments of the threat model.
        filter_params: Other keyword arguments of the filter (``alpha_s``, ``gamma``,
            ``solver``, ...); with several filters, each takes the ones its constructor accepts
            (a keyword no filter accepts is an error).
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
        names = split_filter(self.filter)
        for name in names:
            check_filter_name(name)
            if stage_class(name).role == "threat":
                raise ValueError(f"filter {name!r} is a threat model, not a filter")
        roles = [stage_class(name).role for name in names]
        if len(names) > 1 and len(set(roles)) != len(roles):
            raise ValueError(f"filter {self.filter!r}: combine at most one observation filter and one action filter")
        if len(names) > 1:
            unused = [k for k in self.filter_params if not any(_accepted(stage_class(n), k) for n in names)]
            if unused:
                raise ValueError(f"filter_params {unused} are accepted by none of {list(names)}")
        self.stages()  # every parameter is validated now, not at the first episode

    def stages(self) -> list[Stage]:
        """Fresh stage objects, innermost first."""
        return self._build(self.R, self.R_max)

    def _build(self, R: Any, R_max: Any) -> list[Stage]:
        out: list[Stage] = []
        if self.threat is not None:
            out.append(make_threat(self.threat, R, bounds=self.bounds, **self.threat_params))
        names = sorted(split_filter(self.filter), key=lambda n: stage_class(n).role != "action_filter")
        for name in names:
            params = self.filter_params
            if len(names) > 1:
                params = {k: v for k, v in params.items() if _accepted(stage_class(name), k)}
            out.append(make_filter(name, R_max, bounds=self.bounds, **params))
        return out

    def same_but_intensities(self, other: StageStack) -> bool:
        """Whether ``other`` differs from this stack at most in ``R`` and ``R_max``."""
        return replace(other, R=self.R, R_max=self.R_max) == self

    @staticmethod
    def batched_stages(stacks: Sequence[StageStack], repeat: int = 1) -> list[Stage]:
        """Stages for one batch whose rows fly ``stacks`` in turn, ``repeat`` rows each (row
        ``i * repeat + k`` flies ``stacks[i]``), with per-row ``R`` / ``R_max`` tensors.
        Every stage draws from its rows' episode seeds, so row for row this is what each
        stack's own :meth:`stages` flies.

        Raises:
            ValueError: the stacks differ in more than ``R`` and ``R_max``, or none given.
        """
        import torch

        if not stacks or isinstance(repeat, bool) or not isinstance(repeat, int) or repeat < 1:
            raise ValueError("batched_stages needs at least one stack and an int repeat >= 1")
        first = stacks[0]
        if not all(first.same_but_intensities(s) for s in stacks):
            raise ValueError("batched_stages: the stacks must differ only in R and R_max")
        R = torch.tensor([float(s.R) for s in stacks], dtype=torch.float32).repeat_interleave(repeat)
        R_max = torch.tensor([float(s.R_max) for s in stacks], dtype=torch.float32).repeat_interleave(repeat)
        return first._build(R, R_max)

    @property
    def filters(self) -> tuple[str, ...]:
        """The filter names, as given (``()`` without a filter)."""
        return split_filter(self.filter)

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
