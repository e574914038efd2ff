"""The simulator's side of sensing under a plan: what an adapter set, and what each row carries.

An adapter whose stages sit directly on the simulator sets a
:class:`~uas_sep_env.sensing_filter.SensingPlan` (a threat, then safety filters) around its
call into the env; every fused sensing pass then writes its rows under it
(:mod:`uas_sep_env.sensing_threat`, :mod:`uas_sep_env.sensing_filter`). :class:`PlannedSensing`
keeps that plan, turns it into the kernel's arguments for the rows being sensed, records which
rows' current observation was written under which plan (a reset may sense some rows only), and
keeps what the pass left for the adapters: the kept pairs' columns for the next post-hoc stage
and the action filters' assessments (per-code slack, least barrier) of every row.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from uas_sep_env.aircraft_kernel import AircraftErrors
from uas_sep_env.sensing_filter import SensingPlan
from uas_sep_env.sensing_kernel import KernelFilters, KernelThreat, truth_threat
from uas_sep_env.sensing_threat import AircraftThreat, HeadingDirections

__all__ = ["PlannedSensing"]

_NO_DIRECTIONS = {d: np.zeros((0, 0), d) for d in (np.dtype(np.float32), np.dtype(np.float64))}


class PlannedSensing:
    """The sensing plan of one simulator of ``num_envs`` rows ``n`` aircraft wide.

    Attributes:
        plan: The plan set (``None``: the truth).
        record: Keep the kept pairs' columns of each step's pass (:attr:`recorded`).
        recorded: ``(columns (5, Q_k), directions (4, Q_k))`` of the last step's pass with
            ``record``, else ``None``.
    """

    def __init__(self, num_envs: int, num_aircraft: int) -> None:
        self.num_envs, self.num_aircraft = num_envs, num_aircraft
        self.plan: SensingPlan | None = None
        self.record = False
        self.recorded: tuple[np.ndarray, np.ndarray] | None = None
        self._sensed_under: list[tuple[SensingPlan, np.ndarray]] = []  # (plan, (B,) rows)
        self._directions = HeadingDirections()
        # The assessments of the plan each row was last sensed under: (plan, slack (S, B N, 3),
        # least barrier (S, B N)); rows sensed under another plan hold stale values.
        self._assessed: tuple[SensingPlan, torch.Tensor, torch.Tensor] | None = None

    def set(self, plan: SensingPlan | None, record: bool) -> None:
        self.plan, self.record = plan, bool(record) and plan is not None

    @property
    def any_planned(self) -> bool:
        """Whether some row's current observation was written under a plan."""
        return bool(self._sensed_under)

    def rows_under(self, plan: SensingPlan | None) -> np.ndarray:
        """``(B,)`` bool: the rows whose current observation was written under ``plan`` (a
        matching one; ``None``: the truth)."""
        if plan is None:
            truth = np.ones(self.num_envs, dtype=bool)
            for _, rows in self._sensed_under:
                truth &= ~rows
            return truth
        for written, rows in self._sensed_under:
            if plan.matches(written):
                return rows.copy()
        return np.zeros(self.num_envs, dtype=bool)

    def assessment(self, plan: SensingPlan, position: int) -> tuple[torch.Tensor, torch.Tensor] | None:
        """``(slack (B N, 3), least barrier (B N,))`` of the filter at ``position`` of ``plan``,
        valid for :meth:`rows_under` ``(plan)``; ``None`` where no pass under it assessed."""
        kept = self._assessed
        if kept is None or not kept[0].matches(plan):
            return None
        return kept[1][position], kept[2][position]

    def kernel_inputs(self, index: np.ndarray | None, heading: Callable[[], np.ndarray],
                      stream_base: Callable[[int, np.ndarray | None], np.ndarray],
                      airspace: Any = None, restarting: bool = False
                      ) -> tuple[KernelThreat | None, KernelFilters | None, AircraftErrors | None]:
        """The plan for the batch rows ``index`` (all if ``None``) as the sensing kernel takes it
        (``(None, None, None)``: the truth), recorded as those rows' plan. ``heading()`` gives the
        ``(B, N)`` headings (rad) of every row; ``stream_base(salt, index)`` those rows' stream
        bases (:meth:`uas_sep_env.core.BatchedAirspace._stream_base`). A per-aircraft threat
        (:class:`~uas_sep_env.sensing_threat.AircraftThreat`) advances its state here, once per
        pass, for ``airspace``'s current step (``restarting``: the pass starts those rows'
        episodes), and the filters after it see its shown headings."""
        plan = self.plan
        self._note(plan, index)
        if plan is None:
            return None, None, None
        threat = plan.threat
        filters = plan.kernel_filters(index)
        if isinstance(threat, AircraftThreat):
            aircraft = threat.errors(airspace, index, restarting)
            if self.record or filters is not None:
                shown = aircraft.heading_rad if aircraft.shows_velocity else None
                if shown is None:
                    all_headings = heading()
                    shown = all_headings if index is None else all_headings[index]
                cos, sin = self._directions.of(shown, whole_batch=index is None)
            else:
                cos = sin = _NO_DIRECTIONS[plan.dtype]
            return truth_threat(cos, sin), filters, aircraft
        needs_directions = self.record or filters is not None or (threat is not None and threat.model != "uniform")
        if needs_directions:
            all_headings = heading()
            rows = all_headings if index is None else all_headings[index]
            cos, sin = self._directions.of(rows, whole_batch=index is None)
        else:
            cos = sin = _NO_DIRECTIONS[plan.dtype]
        if threat is None:
            return truth_threat(cos, sin), filters, None
        mode, rates, draw_base, kappa, alpha = threat.kernel_arguments(index, lambda salt: stream_base(salt, index))
        return (mode, rates, draw_base, kappa, alpha, cos, sin, threat.hide), filters, None

    def keep_assessment(self, index: np.ndarray | None, assessed: tuple[torch.Tensor, torch.Tensor] | None) -> None:
        """After a pass over the rows ``index`` (all if ``None``) under the plan set: keep its
        assessments ``(slack (S, R N, 3), least (S, R N))`` (``None``: it made none). A
        whole-batch pass hands its arrays on (fresh each pass, so outputs given out earlier
        keep their values); a partial one updates a copy of the plan's earlier ones."""
        plan = self.plan
        if assessed is None or plan is None:
            if index is None:
                self._assessed = None
            return
        slack, least = assessed
        if index is None:
            self._assessed = (plan, slack, least)
            return
        n, count = self.num_aircraft, len(plan.filters)
        kept = self._assessed
        if kept is not None and kept[0].matches(plan):
            full_slack, full_least = kept[1].clone(), kept[2].clone()
        else:
            full_slack = torch.full((count, self.num_envs * n, 3), float("inf"), dtype=slack.dtype)
            full_least = torch.full((count, self.num_envs * n), float("inf"), dtype=least.dtype)
        flat = torch.from_numpy((index[:, None] * n + np.arange(n)).reshape(-1))
        full_slack[:, flat] = slack
        full_least[:, flat] = least
        self._assessed = (plan, full_slack, full_least)

    def _note(self, plan: SensingPlan | None, index: np.ndarray | None) -> None:
        """Record that the batch rows ``index`` (all if ``None``) are now written under ``plan``
        (``None``: the truth)."""
        if index is None:
            self._sensed_under = [] if plan is None else [(plan, np.ones(self.num_envs, dtype=bool))]
            return
        kept = []
        for written, mask in self._sensed_under:
            mask = mask.copy()
            mask[index] = False
            if plan is not None and plan.matches(written):
                mask[index] = True
                plan = None  # recorded
            if mask.any():
                kept.append((written, mask))
        if plan is not None:
            mask = np.zeros(self.num_envs, dtype=bool)
            mask[index] = True
            kept.append((plan, mask))
        self._sensed_under = kept
