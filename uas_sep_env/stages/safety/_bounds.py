"""Per-aircraft uncertainty bounds for the filters, from what aircraft broadcast.

Remote ID carries each aircraft's horizontal position accuracy (an accuracy category); a
threat model that knows its receiver's state publishes it as ``remote_id["accuracy_m"]``
(:data:`~uas_sep_env.stages.context.REMOTE_ID_FIELDS`). With ``aircraft_bounds="accuracy"``
a filter turns it into a per-aircraft bound ``R_j = min(accuracy_j / kappa_p, R_max)`` (an
unknown accuracy, ``inf``, or none broadcast: ``R_max``), so the worst case is tight around
healthy aircraft and wide around degraded ones, never wider than the filter's design bound
``R_max`` (which keeps its declared output margins honest).

A model that knows only how long each aircraft has flown without a fix publishes
``remote_id["fix_age_s"]``; with ``aircraft_bounds="fix_age"`` a filter bounds each
aircraft's position error by what it can have drifted since: ``e_j = 2 v_max age_j``
(``v_max`` = 36 m/s, the speed envelope: a held fix drifts at most ``v_max age``, a
dead-reckoned one at most ``|v(t) - v(t_f)| age <= 2 v_max age``), so ``R_j = min(e_j /
kappa_p, R_max)``: 0 with a fresh fix, ``R_max`` after ~1 s without one at the paper's
``kappa_p`` = 60 m. It is a bound for loss-of-fix errors only: an aircraft with a fix is
taken to be exact (a model with errors while fixed should publish ``accuracy_m``).
"""

from __future__ import annotations

import torch

from uas_sep_env.bounds import GNSSBounds
from uas_sep_env.constants import MAX_SPEED_MPS
from uas_sep_env.filters.params import Parameter

from ..context import StageContext

__all__ = ["AIRCRAFT_BOUNDS", "FIX_AGE_DRIFT_MPS", "aircraft_bounds"]

AIRCRAFT_BOUNDS: tuple[str, ...] = ("uniform", "accuracy", "fix_age")
"""``aircraft_bounds`` choices: one ``R_max`` for all, or per aircraft from the broadcast
accuracy or from the broadcast age of its fix."""

FIX_AGE_DRIFT_MPS = 2.0 * MAX_SPEED_MPS
"""How fast an aircraft's position error can grow without a fix (m/s), ``2 v_max``."""


def aircraft_bounds(ctx: StageContext, R_max: Parameter, bounds: GNSSBounds, source: str
                    ) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """``(own (B, N), intruder (B, N, K))`` bounds in [0, R_max], or ``(None, None)`` (uniform)."""
    if source == "uniform":
        return None, None
    broadcast = ctx.remote_id.get("accuracy_m" if source == "accuracy" else "fix_age_s")
    if broadcast is None:
        return None, None
    dtype = ctx.observation.dtype
    broadcast = broadcast.to(ctx.device, dtype).reshape(ctx.batch, ctx.num_aircraft)
    accuracy = broadcast if source == "accuracy" else FIX_AGE_DRIFT_MPS * broadcast  # (m)
    cap = R_max.to(ctx.device, dtype).expand(ctx.batch).reshape(-1, 1) if isinstance(R_max, torch.Tensor) \
        else torch.full((ctx.batch, 1), float(R_max), dtype=dtype, device=ctx.device)
    kappa = max(bounds.kappa_pos_m, 1e-12)
    per = torch.where(torch.isfinite(accuracy), accuracy.clamp_min(0.0) / kappa, cap.expand_as(accuracy))
    per = torch.minimum(per, cap.expand_as(per))
    ids = ctx.require_ids(f"a filter with aircraft_bounds={source!r}")
    slots = ids.to(ctx.device, torch.long)
    intruder = torch.gather(per.unsqueeze(1).expand(-1, ctx.num_aircraft, -1), 2, slots.clamp_min(0))
    intruder = torch.where(slots >= 0, intruder, cap.unsqueeze(-1).expand_as(intruder))
    return per, intruder
