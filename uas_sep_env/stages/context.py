"""What a stage may read at one step: :class:`StageContext` (and the truth, for threat models).

Every adapter (Gymnasium wrapper, vector wrapper, TorchRL transform, standalone call) builds
one context per stage call from its env's output, so a stage is written once against this
object. Shapes: ``B`` batch rows (1 for a single env), ``N`` flight slots, ``K`` intruder
slots, ``F`` observation columns.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import torch

from uas_sep_env.filters.pairs import PairList, SlotIndex, read_pairs
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.zones import ZoneMap

__all__ = ["Truth", "StageContext", "REMOTE_ID_FIELDS"]

REMOTE_ID_FIELDS: dict[str, str] = {
    "accuracy_m": "horizontal position accuracy each aircraft broadcasts (m, a bound per axis "
                  "east/north, 95 % or guaranteed as the model states; inf = unknown); filters "
                  "with aircraft_bounds='accuracy' read it",
    "fix_age_s": "seconds since each aircraft's last GNSS fix (0 = fresh)",
}
"""Per-aircraft ``(B, N)`` quantities an aircraft broadcasts over Remote ID besides its
position and velocity; threat models publish them, filters may read them."""


@dataclass(frozen=True)
class Truth:
    """The simulator's true state, readable by threat models only (never by filters).

    Attributes:
        position_m: ``(B, N, 2)`` east/north positions (m).
        speed_mps: ``(B, N)`` ground speeds (m/s).
        heading_rad: ``(B, N)`` headings (rad, counter-clockwise from east).
        distance_to_goal_m: ``(B, N)`` distance left along the route (m).
    """

    position_m: torch.Tensor
    speed_mps: torch.Tensor
    heading_rad: torch.Tensor
    distance_to_goal_m: torch.Tensor

    @classmethod
    def of(cls, airspace: Any, rows: torch.Tensor | slice | None = None) -> Truth:
        """The truth of a :class:`~uas_sep_env.simulator.core.BatchedAirspace` (rows ``rows``)."""
        pick = (lambda x: x) if rows is None else (lambda x: x[rows])
        length = airspace.route_length_m
        to_goal = length - torch.minimum(airspace.along_m, length)
        return cls(pick(airspace.position_m), pick(airspace.speed_mps), pick(airspace.heading_rad),
                   pick(to_goal))


class _Deferred:
    """A value made on first use and kept (shared by the contexts of one chain of stages)."""

    __slots__ = ("_make", "_value")

    def __init__(self, make: Callable[[], Any]) -> None:
        self._make: Callable[[], Any] | None = make
        self._value: Any = None

    @classmethod
    def of(cls, value: Any) -> Any:
        """``value`` itself, or a deferred holder for a zero-argument callable."""
        return cls(value) if callable(value) and not isinstance(value, _Deferred) else value

    def get(self) -> Any:
        if self._make is not None:
            self._value, self._make = self._make(), None
        return self._value


class StageContext:
    """One stage call's inputs.

    Args:
        observation: ``(B, N, F)`` rows the stage receives (the output of the stages inside
            it, or the env's).
        active: ``(B, N)`` bool, aircraft flying.
        layout: The observation layout of ``observation``.
        intruder_ids: ``(B, N, K)`` long flight slot in each intruder slot (-1 empty), if
            known (Remote ID carries each aircraft's identity).
        slot_index: The valid intruder slots from the simulator (saves re-scanning the
            validity flags); ``None`` to scan.
        episode_key: ``(B,)`` int64 key of each row's current episode (random streams).
        step: ``(B,)`` int64 step counter of each row (seconds since the episode began).
        truth: The true state (threat models only), ``None`` when unknown.

    ``slot_index``, ``step`` and ``truth`` may also be zero-argument callables, called on first
    read and kept (shared with :meth:`with_observation`'s contexts): filters never read the
    truth, most stages not the step, and a per-aircraft model not the slots, so the adapters
    defer all three. The adapters read contexts before the
    simulator steps again, as a deferred value reflects the simulator when it is first read.
        remote_id: Per-aircraft broadcast quantities ``(B, N)`` published by inner stages
            (:data:`REMOTE_ID_FIELDS`).
        zones: The GNSS degradation zones of each row's scenario
            (:class:`~uas_sep_env.zones.ZoneMap`), ``None`` when there are none; threat
            models evaluate them at the true positions.
        rows: ``(B,)`` bool rows whose state this call may advance (``None``: all); a partial
            reset processes only the rows it restarts.
        owned: The stage may write its output into :attr:`observation` in place (the
            adapter owns that tensor: a fresh one from the simulator or an inner stage);
            after :meth:`ObservationStage.transform` the input may then be overwritten.
    """

    def __init__(self, observation: torch.Tensor, active: torch.Tensor, layout: ObservationLayout, *,
                 intruder_ids: torch.Tensor | None = None,
                 slot_index: SlotIndex | Callable[[], SlotIndex] | _Deferred | None = None,
                 episode_key: torch.Tensor | None = None,
                 step: torch.Tensor | Callable[[], torch.Tensor] | _Deferred | None = None,
                 truth: Truth | Callable[[], Truth] | _Deferred | None = None,
                 remote_id: Mapping[str, torch.Tensor] | None = None,
                 rows: torch.Tensor | None = None, owned: bool = False,
                 zones: ZoneMap | None = None) -> None:
        self.observation = observation
        self.active = active
        self.layout = layout
        self.intruder_ids = intruder_ids
        self._slot_index = _Deferred.of(slot_index)
        self.episode_key = episode_key
        self._step = _Deferred.of(step)
        self._truth = _Deferred.of(truth)
        self.remote_id = dict(remote_id or {})
        self.rows = rows
        self.owned = owned
        self.zones = zones
        self._pairs: PairList | None = None

    @property
    def step(self) -> torch.Tensor | None:
        """``(B,)`` int64 step counter of each row, ``None`` when unknown."""
        return self._step.get() if isinstance(self._step, _Deferred) else self._step

    @property
    def slot_index(self) -> SlotIndex | None:
        """The simulator's valid intruder slots, ``None`` to scan the rows' validity flags."""
        return self._slot_index.get() if isinstance(self._slot_index, _Deferred) else self._slot_index

    @property
    def truth(self) -> Truth | None:
        """The true state (threat models only), ``None`` when unknown."""
        return self._truth.get() if isinstance(self._truth, _Deferred) else self._truth

    @property
    def batch(self) -> int:
        """``B``."""
        return self.observation.shape[0]

    @property
    def num_aircraft(self) -> int:
        """``N``."""
        return self.observation.shape[1]

    @property
    def device(self) -> torch.device:
        return self.observation.device

    def pairs(self) -> PairList:
        """The valid (observer, slot) pairs of :attr:`observation` (read once, cached)."""
        if self._pairs is None:
            self._pairs = read_pairs(self.layout, self.observation, self.active, self.slot_index)
        return self._pairs

    def with_observation(self, observation: torch.Tensor, layout: ObservationLayout | None = None,
                         remote_id: Mapping[str, torch.Tensor] | None = None) -> StageContext:
        """The context of the next stage: the new rows, everything else shared (stages keep
        slot validity and order, so the simulator's slot index still applies)."""
        merged = {**self.remote_id, **(remote_id or {})}
        return self._replaced(observation=observation, layout=layout or self.layout, remote_id=merged)

    def with_active(self, active: torch.Tensor) -> StageContext:
        """The same context with ``(B, N)`` ``active`` as the rows that are decisions (e.g.
        without sub-envs about to restart); deferred values stay shared."""
        return self._replaced(active=active)

    def with_owners(self, owners: torch.Tensor) -> StageContext:
        """The same context in which only the pairs of the ``(B, N)`` bool ``owners`` exist
        (the slot index keeps their pairs, in order; the rows are unchanged): a stage asked
        about some aircraft only does their pairs' work, with the values it would give them
        on the whole context (each aircraft's result depends on its own pairs)."""
        if self.slot_index is not None:
            row, slot, group = self.slot_index.row, self.slot_index.slot, self.slot_index.group
        else:
            pairs = self.pairs()
            row, slot, group = pairs.row, pairs.slot, pairs.group
        keep = owners.to(row.device, torch.bool).reshape(-1).index_select(0, row)
        return self._replaced(slot_index=SlotIndex(row[keep], slot[keep], group[keep]))

    def _replaced(self, **changes: Any) -> StageContext:
        values = {"observation": self.observation, "active": self.active, "layout": self.layout,
                  "intruder_ids": self.intruder_ids, "slot_index": self._slot_index,
                  "episode_key": self.episode_key, "step": self._step, "truth": self._truth,
                  "remote_id": self.remote_id, "rows": self.rows, "owned": self.owned, "zones": self.zones}
        values.update(changes)
        return StageContext(values.pop("observation"), values.pop("active"), values.pop("layout"), **values)

    def require_truth(self, who: str) -> Truth:
        """The truth, or a clear error for a stage used where no simulator is attached."""
        if self.truth is None:
            raise RuntimeError(f"{who} is a threat model that needs the simulator's true state; "
                               "apply it through an env adapter (wrapper, vector wrapper or "
                               "TorchRL transform on a UASSep env), not on bare observations")
        return self.truth

    def require_ids(self, who: str) -> torch.Tensor:
        """The intruder ids, or a clear error."""
        if self.intruder_ids is None:
            raise RuntimeError(f"{who} needs the intruder ids (which aircraft is in which slot); "
                               "pass intruder_ids=... (info['intruder_ids'] of UASSep-v0)")
        return self.intruder_ids
