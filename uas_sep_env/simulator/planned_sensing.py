"""The simulator's side of sensing under its stage plan: the part of the plan the fused pass
applies, as the kernel takes it, and what the pass left for the action filters.

Before every pass the simulator sets :attr:`PlannedSensing.plan` from its
:class:`~uas_sep_env.stages.plan.StagePlan` (a threat, then safety filters; ``None``: the
truth); every fused sensing pass then writes its rows under it (:mod:`uas_sep_env.simulator.sensing_threat`,
:mod:`uas_sep_env.simulator.sensing_filter`). :class:`PlannedSensing` turns that plan into the kernel's
arguments for the rows being sensed and keeps the action filters' assessments (per-code slack,
least barrier) of every row.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from uas_sep_env.simulator.aircraft_kernel import AircraftErrors
from uas_sep_env.simulator.sensing_filter import SensingPlan
from uas_sep_env.simulator.sensing_kernel import KernelFilters, KernelThreat, truth_threat
from uas_sep_env.simulator.sensing_threat import AircraftThreat, HeadingDirections

__all__ = ["PlannedSensing"]

_NO_DIRECTIONS = {d: np.zeros((0, 0), d) for d in (np.dtype(np.float32), np.dtype(np.float64))}


class PlannedSensing:
    """The sensing plan of one simulator of ``num_envs`` rows ``n`` aircraft wide.

    Attributes:
        plan: The plan the next pass writes under (``None``: the truth).
    """

    def __init__(self, num_envs: int, num_aircraft: int) -> None:
        self.num_envs, self.num_aircraft = num_envs, num_aircraft
        self.plan: SensingPlan | None = None
        self._directions = HeadingDirections()
        # The assessments of the plan's last passes: (plan, slack (S, B N, 3), least barrier
        # (S, B N)); rows a pass under another plan wrote hold stale values.
        self._assessed: tuple[SensingPlan, torch.Tensor, torch.Tensor] | None = None

    def assessment(self, plan: SensingPlan, position: int) -> tuple[torch.Tensor, torch.Tensor] | None:
        """``(slack (B N, 3), least barrier (B N,))`` of the filter at ``position`` of ``plan``;
        ``None`` where no pass under it assessed."""
        kept = self._assessed
        if kept is None or not kept[0].matches(plan):
            return None
        return kept[1][position], kept[2][position]

    def kernel_inputs(self, index: np.ndarray | None, heading: Callable[[], np.ndarray],
                      stream_base: Callable[[int, np.ndarray | None], np.ndarray],
                      airspace: Any = None, restarting: bool = False
                      ) -> tuple[KernelThreat | None, KernelFilters | None, AircraftErrors | None]:
        """The plan for the batch rows ``index`` (all if ``None``) as the sensing kernel takes it
        (``(None, None, None)``: the truth). ``heading()`` gives the
        ``(B, N)`` headings (rad) of every row; ``stream_base(salt, index)`` those rows' stream
        bases (:meth:`uas_sep_env.simulator.core.BatchedAirspace._stream_base`). A per-aircraft threat
        (:class:`~uas_sep_env.simulator.sensing_threat.AircraftThreat`) advances its state here, once per
        pass, for ``airspace``'s current step (``restarting``: the pass starts those rows'
        episodes), and the filters after it see its shown headings."""
        plan = self.plan
        if plan is None:
            return None, None, None
        threat = plan.threat
        filters = plan.kernel_filters(index)
        if isinstance(threat, AircraftThreat):
            aircraft = threat.errors(airspace, index, restarting)
            if filters is not None:
                shown = aircraft.heading_rad if aircraft.shows_velocity else None
                if shown is None:
                    all_headings = heading()
                    shown = all_headings if index is None else all_headings[index]
                cos, sin = self._directions.of(shown, whole_batch=index is None)
            else:
                cos = sin = _NO_DIRECTIONS[plan.dtype]
            return truth_threat(cos, sin), filters, aircraft
        if filters is not None or (threat is not None and threat.model != "uniform"):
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
