r"""The predictive action filter's math: per action code, can the aircraft stay separated?

A candidate command ``a in {-1, 0, +1}`` (codes 0, 1, 2) is applied for one second, then a
**backup** command ``b in {-1, 0, +1}`` is held for the rest of the horizon ``H``; the own
aircraft follows the environment's own speed law every second,
``v(k) = clip(v(k-1) + 2.57 c_k, 7.5, 36)`` (:func:`uas_sep_env.simulator.dynamics.next_speed`, one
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

**Two implementations of one definition.** :func:`closest_approach` and
:func:`predictive_slack` (torch, any device) are the reference: they evaluate all ``9 H``
samples. :func:`predictive_assessment` runs, on the CPU, the compiled kernel
:mod:`uas_sep_env.filters.plan_kernel` instead: the same whole-step samples, but each plan
walked only while its speed changes and its constant-speed stretch minimised in closed form
(the two integers around the vertex of a quadratic), the plans of a block of pairs walked
together in vectorised lanes. It computes in float64; it takes the same decisions as the
reference evaluated in float64 (``tests/filters/test_predictive_kernel.py``), and its slack
differs from the float32 reference only by that reference's rounding.

**Right of way** (the coordination-aware variant): a pair constrains only its give-way
aircraft, by the rules of the air (:func:`give_way`): the overtaking aircraft gives way, both
give way head-on, and otherwise the aircraft that has the other on its right gives way. Of a
converging crossing pair one yields and the other stands on, which removes the lockstep in
which both decelerate (see docs/filters.md, "Why Algorithm 1 harms this policy").
"""

from __future__ import annotations

import math

import numpy as np
import torch

from uas_sep_env.bounds import GNSSBounds
from uas_sep_env.constants import MAX_SPEED_MPS, MIN_SPEED_MPS, NMAC_DISTANCE_M, SPEED_STEP_MPS, STEP_S
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.simulator.dynamics import SPEED_CHANGE_OF_CODE, next_speed

from . import plan_kernel
from .fused import paper_worst_case_fused, use_fused
from .pairs import PairList, SlotIndex, read_pairs
from .params import Parameter
from .worst_case import WorstCaseState, fused_covers, worst_case_state

__all__ = ["BACKUPS", "own_displacement", "closest_approach", "give_way", "predictive_slack",
           "predictive_assessment", "speed_law", "plan_pairs"]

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


def speed_law(horizon_s: int, step_s: float = STEP_S) -> plan_kernel.SpeedLaw:
    """The environment's speed law and a horizon of ``horizon_s`` steps, as the kernels read it."""
    return plan_kernel.SpeedLaw(SPEED_STEP_MPS, MIN_SPEED_MPS, MAX_SPEED_MPS, float(step_s), int(horizon_s))


def _float64(x: torch.Tensor | np.ndarray) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.ascontiguousarray(x, dtype=np.float64)


def plan_pairs(row: torch.Tensor | np.ndarray, r_east: torch.Tensor | np.ndarray, r_north: torch.Tensor | np.ndarray,
               own_speed: torch.Tensor | np.ndarray, speed: torch.Tensor | np.ndarray,
               directions: tuple[torch.Tensor | np.ndarray, ...],
               constrain: torch.Tensor | None = None) -> plan_kernel.PlanPairs:
    """The kernels' :class:`~uas_sep_env.filters.plan_kernel.PlanPairs` (float64 copies) of
    ``Q`` pairs sorted by row: ``r = p_i - p_j`` (m), ``v_i``, ``v_j`` (m/s), ``(cos psi_i,
    sin psi_i, cos psi_j, sin psi_j)`` and the pairs that count (default: all)."""
    row_np = row.detach().cpu().numpy() if isinstance(row, torch.Tensor) else np.asarray(row)
    q = row_np.shape[0]
    counts = np.ones(q, dtype=np.bool_) if constrain is None else constrain.detach().cpu().numpy().astype(np.bool_)
    ci, si, cj, sj = (_float64(d) for d in directions)
    return plan_kernel.PlanPairs(np.ascontiguousarray(row_np, dtype=np.int64), _float64(r_east), _float64(r_north),
                                 _float64(own_speed), _float64(speed), ci, si, cj, sj, counts)


def _state_pairs(state: WorstCaseState, constrain: torch.Tensor | None) -> plan_kernel.PlanPairs:
    pairs = state.pairs
    return plan_pairs(pairs.row, state.r_east, state.r_north, pairs.gather_row(state.row_speed),
                      state.intruder_speed, (*pairs.own_direction, *pairs.direction), constrain)


def _kernel_slack(pairs: plan_kernel.PlanPairs, num_rows: int, horizon_s: int, d_safe_m: float, step_s: float,
                  backup: str) -> torch.Tensor:
    worst = np.full((num_rows, 3), np.inf)
    plan_kernel.predictive_rows(pairs, speed_law(horizon_s, step_s), backup == "best", float(d_safe_m), worst)
    return torch.from_numpy(worst)


def predictive_assessment(layout: ObservationLayout, observation: torch.Tensor, R_max: Parameter, *,
                          horizon_s: int, d_safe_m: float = NMAC_DISTANCE_M, bounds: GNSSBounds,
                          alpha_s: Parameter = 5.0, solver: str = "paper", backup: str = "best",
                          right_of_way: bool = False, pairs: PairList | None = None,
                          index: SlotIndex | None = None, own_R_max: torch.Tensor | None = None,
                          intruder_R_max: torch.Tensor | None = None, step_s: float = STEP_S,
                          kernel: str = "auto") -> torch.Tensor:
    """``(..., N, 3)`` slack per code of observation rows ``(..., N, F)`` (what the predictive
    filter assesses): the worst-case state over ``U(o, R_max)``, then :func:`predictive_slack`.

    ``kernel``: ``"torch"`` (the reference), ``"fused"`` (the compiled kernels: the paper
    worst case of :func:`~uas_sep_env.filters.fused.paper_worst_case_fused` where it covers
    the options, then :mod:`~uas_sep_env.filters.plan_kernel`), ``"auto"`` (fused on the
    CPU where numba is installed). ``pairs``: the rows' pair list if already read (needed
    for ``right_of_way``); ``index``: the simulator's slot index.
    """
    if backup not in BACKUPS:
        raise ValueError(f"unknown backup {backup!r}; choose one of {BACKUPS}")
    fast = use_fused(kernel, observation, plan_kernel.AVAILABLE, (R_max, alpha_s))
    if not fast:
        pairs = pairs if pairs is not None else read_pairs(layout, observation, None, index)
        state = worst_case_state(layout, observation, R_max, bounds=bounds, alpha_s=alpha_s, solver=solver,
                                 pairs=pairs, own_R_max=own_R_max, intruder_R_max=intruder_R_max)
        constrain = give_way(state.pairs) if right_of_way else None
        return predictive_slack(state, horizon_s, d_safe_m=d_safe_m, constrain=constrain, step_s=step_s,
                                backup=backup)
    rows = observation.contiguous()
    num_rows = rows.numel() // rows.shape[-1]
    if right_of_way and pairs is None:
        pairs = read_pairs(layout, rows, None, index)
    if fused_covers(solver, bounds, own_R_max, intruder_R_max):
        worst = paper_worst_case_fused(layout, rows, R_max, bounds.kappa_pos_m, bounds.kappa_speed_mps, alpha_s,
                                       pairs, index, write=False)
        out, own_row, _ = worst.state
        constrain = give_way(pairs) if right_of_way and pairs is not None else None
        kernel_pairs = plan_pairs(worst.pairs.row, out[0], out[1], own_row, out[2], worst.pairs.directions, constrain)
    else:
        pairs = pairs if pairs is not None else read_pairs(layout, rows, None, index)
        state = worst_case_state(layout, rows, R_max, bounds=bounds, alpha_s=alpha_s, solver=solver, pairs=pairs,
                                 own_R_max=own_R_max, intruder_R_max=intruder_R_max)
        kernel_pairs = _state_pairs(state, give_way(state.pairs) if right_of_way else None)
    slack = _kernel_slack(kernel_pairs, num_rows, horizon_s, d_safe_m, step_s, backup)
    return slack.to(observation.dtype).reshape(*observation.shape[:-1], 3)
