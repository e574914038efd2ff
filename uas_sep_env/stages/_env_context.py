"""Building a :class:`StageContext` from a UASSep simulator and the rows a stage receives
(shared by the Gymnasium, vector and TorchRL adapters)."""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from uas_sep_env.layout import ObservationLayout
from uas_sep_env.zones import ZoneMap

from .context import StageContext, Truth

__all__ = ["env_context", "find_airspace", "to_tensor_dict", "PASS_THROUGH"]

PASS_THROUGH = ("OrderEnforcing", "PassiveEnvChecker", "TimeLimit", "RecordEpisodeStatistics")
"""Gymnasium wrappers (single and vector, by class name) that hand the rows on untouched."""


def find_airspace(env: Any) -> Any | None:
    """The :class:`~uas_sep_env.simulator.core.BatchedAirspace` under a (wrapped) env, or ``None``."""
    seen = 0
    while env is not None and seen < 64:
        airspace = getattr(env, "airspace", None)
        if airspace is not None and hasattr(airspace, "episode_keys"):
            return airspace
        nxt = getattr(env, "unwrapped", None)
        if nxt is env:
            nxt = getattr(env, "env", None)
        env, seen = nxt, seen + 1
    return None


def to_tensor_dict(values: Mapping[str, Any] | None, shape: tuple[int, ...],
                   device: torch.device) -> dict[str, torch.Tensor]:
    """NumPy / torch arrays of ``shape`` as float tensors on ``device``."""
    out: dict[str, torch.Tensor] = {}
    for key, value in (values or {}).items():
        tensor = value if isinstance(value, torch.Tensor) else torch.as_tensor(np.asarray(value))
        out[key] = tensor.to(device=device, dtype=torch.float32).reshape(shape)
    return out


def env_context(airspace: Any | None, observation: torch.Tensor, active: torch.Tensor,
                layout: ObservationLayout, *, intruder_ids: torch.Tensor | None = None,
                remote_id: Mapping[str, torch.Tensor] | None = None,
                rows: torch.Tensor | None = None, owned: bool = False,
                from_simulator: bool = True) -> StageContext:
    """The context of rows ``(B, N, F)`` that came from ``airspace`` (all its rows).

    ``from_simulator``: the rows' intruder slots are the simulator's (nothing but stages lies
    between); then the context carries the simulator's slot
    index, else the stages read the intruders from the rows' validity flags and the
    intruder ids of the slots the rows mark empty are ``-1``.

    Without a simulator (a foreign env, stored transitions) the context has no truth, no
    slot index and no episode keys; stages that need them raise a clear error.
    """
    if airspace is None:
        return StageContext(observation, active, layout, intruder_ids=intruder_ids,
                            remote_id=remote_id, rows=rows, owned=owned)
    device = observation.device
    ids = intruder_ids if intruder_ids is not None else airspace.intruder_ids.to(device)
    if from_simulator:  # read on first use (a stage that reads no pairs never builds it)
        index = airspace.slot_index if device == airspace.device else _SlotsOf(airspace, device)
    else:  # the rows decide which slots hold an intruder
        index = None
        _, slots = layout.split(observation)
        ids = torch.where(slots[..., layout.intruder_index("valid")] != 0, ids.to(device), -1)
    return StageContext(
        observation, active, layout, intruder_ids=ids,
        slot_index=index,
        episode_key=airspace.episode_keys().to(device),
        step=_StepOf(airspace, device), truth=functools.partial(Truth.of, airspace),
        remote_id=remote_id, rows=rows, owned=owned, zones=_zones(airspace))


class _StepOf:
    """``airspace``'s time step as a long tensor on ``device`` (a class, not a lambda, so a
    context -- and an adapter holding one -- pickles)."""

    __slots__ = ("airspace", "device")

    def __init__(self, airspace: Any, device: torch.device) -> None:
        self.airspace, self.device = airspace, device

    def __call__(self) -> torch.Tensor:
        return self.airspace.time_s.to(device=self.device, dtype=torch.long)


class _SlotsOf:
    """``airspace``'s slot index on ``device`` (picklable, as :class:`_StepOf`)."""

    __slots__ = ("airspace", "device")

    def __init__(self, airspace: Any, device: torch.device) -> None:
        self.airspace, self.device = airspace, device

    def __call__(self) -> Any:
        return self.airspace.slot_index().to(self.device)


def _zones(airspace: Any) -> ZoneMap | None:
    cached = getattr(airspace, "zone_map", None)
    return cached() if callable(cached) else ZoneMap.of(airspace.scenarios)
