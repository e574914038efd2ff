"""The Gymnasium envs' ``info`` entries of a stage plan's reports (single and vector env)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from uas_sep_env.stages.base import ActionStage, rate
from uas_sep_env.stages.plan import StagePlan

__all__ = ["ReportTally"]


class ReportTally:
    """The envs' ``info`` entries of a :class:`StagePlan`'s reports, with each action filter's
    running episode counts (decisions, overrides, infeasible) per env row.

    Args:
        plan: The plan.
        num_envs: Rows ``B``.
    """

    def __init__(self, plan: StagePlan, num_envs: int) -> None:
        self.keys = [s.report_key for s in plan.stages[:plan.given] if isinstance(s, ActionStage)]
        self.counts = {key: np.zeros((num_envs, 3), dtype=np.int64) for key in self.keys}

    def restart(self, rows: np.ndarray | None = None) -> None:
        """Zero the counts of ``rows`` (``(B,)`` bool; all if ``None``)."""
        for counts in self.counts.values():
            counts[slice(None) if rows is None else rows] = 0

    def info(self, result: Any, ended: np.ndarray, row: int | None = None,
             restarting: np.ndarray | None = None) -> dict[str, Any]:
        """The stack's ``info`` entries of ``result``: ``remote_id``, each filter's report
        and, for the rows of ``ended`` (``(B,)`` bool), its episode rates. ``row``: one
        env row (single env: ``(N,)`` arrays, ``decisions`` an int, rates as floats), else
        every row (vector env: batched, rates masked with ``"_" + key + "_episode"``);
        ``restarting``: rows whose counts restart before this step's count."""
        info: dict[str, Any] = {}
        if result.remote_id:
            info["remote_id"] = {k: _host(v, row) for k, v in result.remote_id.items()}
        for key, report in result.reports.items():
            entry = {k: _host(v, row) for k, v in report.items()}
            counts = self.counts[key]
            if restarting is not None:
                counts[restarting] = 0
            step = np.stack([report["decisions"].cpu().numpy(), report["overridden"].sum(-1).cpu().numpy(),
                             report["infeasible"].sum(-1).cpu().numpy()], -1)
            counts += step
            if row is not None:
                entry["decisions"] = int(entry["decisions"])
                info[key] = entry
                if ended[row]:
                    info[f"{key}_episode"] = _episode_rates(counts[row])
                continue
            info[key] = entry
            if ended.any():
                d, o, i = counts.T
                info[f"{key}_episode"] = {
                    "override_rate": np.array([rate(a, b) for a, b in zip(o, d, strict=True)]),
                    "infeasibility_rate": np.array([rate(a, b) for a, b in zip(i, d, strict=True)]),
                    "decisions": d.copy(), "overrides": o.copy(), "infeasible": i.copy()}
                info[f"_{key}_episode"] = ended.copy()
        return info


def _host(value: torch.Tensor, row: int | None) -> np.ndarray:
    array = value.cpu().numpy()
    return array if row is None else array[row]


def _episode_rates(counts: np.ndarray) -> dict[str, Any]:
    decisions, overrides, infeasible = (int(c) for c in counts)
    return {"override_rate": rate(overrides, decisions), "infeasibility_rate": rate(infeasible, decisions),
            "decisions": decisions, "overrides": overrides, "infeasible": infeasible}
