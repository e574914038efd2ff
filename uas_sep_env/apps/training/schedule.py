"""The degradation intensity ``R`` over a training run, and the tensor the transform reads.

Training under degradation builds one
:class:`~uas_sep_env.filters.GNSSDegradationTransform` whose ``R`` is a float tensor of
shape ``(num_envs,)`` (one value per batch row). The trainer never rebuilds the transform:
between PPO iterations it writes the schedule's value into that tensor **in place**
(``R.fill_(value)``), so the next rollout is degraded at the new intensity. That in-place
contract (the transform reads the tensor it was given at every step, it does not copy it)
is tested in ``tests/training/test_schedule.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from uas_sep_env.validation import check_choice, check_unit_interval

__all__ = ["SCHEDULES", "DegradationSchedule"]

SCHEDULES: tuple[str, ...] = ("constant", "linear")
"""Names accepted by :attr:`DegradationSchedule.kind` (``TrainConfig.degradation_schedule``)."""


@dataclass(frozen=True)
class DegradationSchedule:
    """``R`` as a function of the PPO iteration.

    ``"constant"``: ``R = r_end`` throughout. ``"linear"``: ``R`` goes linearly from
    ``r_start`` at iteration 1 to ``r_end`` at iteration ``L = max(1, round(ramp_fraction *
    iterations))`` and stays there. Progress is counted in iterations, not wall time, so the same config gives
    the same schedule whatever the machine (a run stopped early by its wall-time limit just
    ends earlier on the ramp; set ``iterations`` to what the budget allows).

    Args:
        kind: ``"constant"`` or ``"linear"``.
        r_end: Final (or constant) intensity, in [0, 1].
        r_start: First intensity of a linear ramp, in [0, 1] (unused by ``"constant"``).
        ramp_fraction: Share of ``iterations`` the ramp lasts, in (0, 1].
        iterations: Iterations of the run (>= 1), ``TrainConfig.iterations``.
        row_fraction: Share of the batch rows that are degraded, in (0, 1]: the first
            ``max(1, round(row_fraction * num_envs))`` rows get ``R``, the others 0 (nominal
            observations), so one batch mixes both; 1 degrades every row.
    """

    kind: str = "constant"
    r_end: float = 0.5
    r_start: float = 0.0
    ramp_fraction: float = 0.5
    iterations: int = 1
    row_fraction: float = 1.0

    def __post_init__(self) -> None:
        check_choice(self.kind, "degradation_schedule", SCHEDULES)
        check_unit_interval(self.r_end, "degradation_r")
        check_unit_interval(self.r_start, "degradation_r_start")
        if not 0.0 < float(self.ramp_fraction) <= 1.0:
            raise ValueError(
                f"degradation_ramp_fraction must be in (0, 1], got {self.ramp_fraction!r}"
            )
        if not 0.0 < float(self.row_fraction) <= 1.0:
            raise ValueError(
                f"degradation_row_fraction must be in (0, 1], got {self.row_fraction!r}"
            )
        if isinstance(self.iterations, bool) or not isinstance(self.iterations, int) or self.iterations < 1:
            raise ValueError(f"iterations must be an int >= 1, got {self.iterations!r}")

    def value(self, iteration: int) -> float:
        """``R`` for the rollout of PPO iteration ``iteration`` (1-based)."""
        if self.kind == "constant":
            return float(self.r_end)
        ramp_end = max(1, round(self.ramp_fraction * self.iterations))
        if ramp_end == 1:
            return float(self.r_end)
        progress = min(1.0, max(0.0, (iteration - 1) / (ramp_end - 1)))
        return float(self.r_start + (self.r_end - self.r_start) * progress)

    def maximum(self) -> float:
        """The largest ``R`` of the run (the transform's spec bounds must hold for it)."""
        return float(self.r_end) if self.kind == "constant" else max(self.r_start, self.r_end)

    def degraded_rows(self, num_envs: int) -> int:
        """How many of ``num_envs`` batch rows are degraded (the first ones)."""
        return min(num_envs, max(1, round(self.row_fraction * num_envs)))

    def fill(self, R: torch.Tensor, iteration: int) -> torch.Tensor:
        """Write the intensities of ``iteration`` into ``R`` (``(num_envs,)``) **in place**
        and return it: ``value(iteration)`` on the degraded rows, 0 on the others."""
        k = self.degraded_rows(R.shape[0])
        R[:k].fill_(self.value(iteration))
        R[k:].fill_(0.0)
        return R

    def tensor(self, num_envs: int, iteration: int = 1) -> torch.Tensor:
        """A fresh ``(num_envs,)`` float32 tensor filled as :meth:`fill` does."""
        return self.fill(torch.zeros(num_envs, dtype=torch.float32), iteration)
