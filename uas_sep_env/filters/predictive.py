r"""The predictive action filter's math: per action code, can the aircraft stay separated?

A candidate command ``a in {-1, 0, +1}`` (codes 0, 1, 2) is applied for one second, then a
**backup** command ``b in {-1, 0, +1}`` is held for the rest of the horizon ``H``; the own
aircraft follows the environment's own speed law every second,
``v(k) = clip(v(k-1) + 2.57 c_k, 7.5, 36)`` (:func:`uas_sep_env.dynamics.next_speed`, one
implementation) along its heading ``d_i``, while each intruder in view keeps its velocity
``v_j d_j``. From the (worst-case) state ``s*`` at the decision time,

.. math::

    r_{ab}(t) = r^* + S_{ab}(t)\, d_i - t\, v^*_j d_j, \qquad S_{ab}(t) = \sum_{k=1}^{t} v_{ab}(k),
    \qquad t = 1, \dots, H

(``r = p_i - p_j``; positions move with the new speed each second, as the simulator steps).
Since ``|r_ab(t)|^2 = |w(t)|^2 + 2 S_ab(t)\, w(t)^\top d_i + S_ab(t)^2`` with
``w(t) = r^* - t v^*_j d_j`` independent of the commands, the per-pair work is shared by the
nine plans. The closest approach of code ``a`` against one intruder is that of its best
backup, ``max_b min_t |r_ab(t)|``: a command is vetoed only when it leaves no way to stay
clear afterwards (a backup-controller certificate, as in predictive safety filters and
shields), not merely because holding it for the whole horizon would conflict. An action's
**slack** is ``min_k max_b min_t |r_ab(t)| - D_safe`` over the intruders ``k`` in metres
(``>= 0``: certified, at the worst case, with intruders at constant velocity); ``+inf``
without an intruder in view. ``backup="hold_action"`` restricts the backup to ``b = a``
(hold the candidate for the whole horizon).

**Right of way** (the coordination-aware variant): a pair constrains only its give-way
aircraft, by the rules of the air (:func:`give_way`): the overtaking aircraft gives way, both
give way head-on, and otherwise the aircraft that has the other on its right gives way. Of a
converging crossing pair one yields and the other stands on, which removes the lockstep in
which both decelerate (see docs/filters.md, "Why Algorithm 1 harms this policy").
"""

from __future__ import annotations

import math

import torch

from uas_sep_env.constants import NMAC_DISTANCE_M, STEP_S
from uas_sep_env.dynamics import SPEED_CHANGE_OF_CODE, next_speed

from .pairs import PairList
from .worst_case import WorstCaseState

__all__ = ["BACKUPS", "own_displacement", "closest_approach", "give_way", "predictive_slack"]

BACKUPS: tuple[str, ...] = ("best", "hold_action")
"""Backup plans after the first second: the best of the three codes, or the candidate held."""


def own_displacement(speed_mps: torch.Tensor, horizon_s: int, step_s: float = STEP_S) -> torch.Tensor:
    """``(3, 3, ..., H)`` distance flown along the heading after ``t = 1..H`` steps of code
    ``a`` (first axis) for one step then code ``b`` (second axis), from speeds ``(...)``
    (the environment's speed law each step)."""
    change = speed_mps.new_tensor(SPEED_CHANGE_OF_CODE)
    shape = [1] * speed_mps.ndim
    first = next_speed(speed_mps.unsqueeze(0), change.reshape(3, *shape))          # (3, ...)
    v = first.unsqueeze(1).expand(3, 3, *speed_mps.shape)                           # (a, b, ...)
    then = change.reshape(1, 3, *shape)
    speeds = [v]
    for _ in range(horizon_s - 1):  # H small steps over (3, 3, ...) tensors, not over aircraft
        v = next_speed(v, then)
        speeds.append(v)
    return torch.cumsum(torch.stack(speeds, dim=-1), dim=-1) * step_s


def closest_approach(state: WorstCaseState, horizon_s: int, step_s: float = STEP_S,
                     backup: str = "best") -> torch.Tensor:
    """``(3, Q)`` closest approach (m) of every pair over ``t = 1..H`` s per first code: with
    its best backup (``backup="best"``) or with the code held (``"hold_action"``)."""
    if backup not in BACKUPS:
        raise ValueError(f"unknown backup {backup!r}; choose one of {BACKUPS}")
    pairs: PairList = state.pairs
    own_speed = pairs.gather_row(state.row_speed)
    s = own_displacement(own_speed, horizon_s, step_s)                        # (3, 3, Q, H)
    t = torch.arange(1, horizon_s + 1, device=own_speed.device, dtype=own_speed.dtype) * step_s
    (ci, si), (cj, sj) = pairs.own_direction, pairs.direction
    wx = state.r_east.unsqueeze(-1) - t * (state.intruder_speed * cj).unsqueeze(-1)   # (Q, H)
    wy = state.r_north.unsqueeze(-1) - t * (state.intruder_speed * sj).unsqueeze(-1)
    ww = wx * wx + wy * wy
    wd = wx * ci.unsqueeze(-1) + wy * si.unsqueeze(-1)
    closest_sq = (ww + s * (2.0 * wd + s)).amin(-1)                               # (3, 3, Q)
    if backup == "hold_action":
        best_sq = torch.diagonal(closest_sq, dim1=0, dim2=1).T                      # (3, Q)
    else:
        best_sq = closest_sq.amax(1)
    return best_sq.clamp(min=0.0).sqrt()


def _wrap(angle: torch.Tensor) -> torch.Tensor:
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi


def give_way(pairs: PairList, right_of_way_deg: float = 10.0, head_on_deg: float = 20.0,
             overtaking_deg: float = 70.0) -> torch.Tensor:
    """``(Q,)`` bool: observer ``i`` must give way to the intruder of the pair, by the rules of
    the air: when overtaking it (approaching from within ``overtaking_deg`` of its tail with
    the intruder ahead), when the two approach head-on (headings opposed within
    ``head_on_deg``: both give way), and otherwise when the intruder is on ``i``'s right (an
    overtaken aircraft stands on)."""
    bearing = _wrap(torch.atan2(-pairs.r_north, -pairs.r_east) - pairs.own_heading)      # of j, from i
    seen_from_j = _wrap(torch.atan2(pairs.r_north, pairs.r_east) - pairs.heading)         # of i, from j
    heading_gap = _wrap(pairs.heading - pairs.own_heading)
    rear = math.pi - math.radians(overtaking_deg)
    overtaking = (seen_from_j.abs() > rear) & (bearing.abs() < math.pi / 2)
    overtaken = (bearing.abs() > rear) & (seen_from_j.abs() < math.pi / 2)
    head_on = heading_gap.abs() >= math.pi - math.radians(head_on_deg)
    margin = math.radians(right_of_way_deg)
    on_right = (bearing < -margin) & (bearing > -math.pi + margin)
    return overtaking | head_on | (on_right & ~overtaken)


def predictive_slack(state: WorstCaseState, horizon_s: int, *, d_safe_m: float = NMAC_DISTANCE_M,
                     constrain: torch.Tensor | None = None, step_s: float = STEP_S,
                     backup: str = "best") -> torch.Tensor:
    """``(..., N, 3)`` slack per code: closest approach minus ``D_safe`` over the pairs of
    each row (``constrain``: ``(Q,)`` bool, the pairs that count, e.g. :func:`give_way`);
    ``+inf`` for rows without a constraining pair."""
    pairs = state.pairs
    margin = closest_approach(state, horizon_s, step_s, backup) - d_safe_m        # (3, Q)
    if constrain is not None:
        margin = torch.where(constrain, margin, torch.full_like(margin, math.inf))
    cells = (pairs.row.unsqueeze(-1) * 3 + torch.arange(3, device=margin.device)).reshape(-1)
    worst = margin.new_full((pairs.num_rows * 3,), math.inf)
    worst = worst.scatter_reduce(0, cells, margin.T.reshape(-1), reduce="amin", include_self=True)
    return pairs.dense_rows(worst.view(pairs.num_rows, 3))
