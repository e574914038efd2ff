"""Discrete-time CBF action filter (seed paper, Algorithm 1), generalised to every intruder
in view.

At the worst-case state ``s*`` (:func:`~uas_sep_env.filters.worst_case.worst_case_state`),
for each action ``a in {-1, 0, +1}`` (codes 0, 1, 2) the next relative state is predicted
with the environment's own speed law (:func:`uas_sep_env.simulator.dynamics.next_speed`, one
implementation): ``v_i' = clip(v*_i + 2.57 a, 7.5, 36)``, intruders keep their velocity,
headings are constant, ``dt = 1 s``:

.. math::

    v_{rel}' = v_i' d_i - v^*_j d_j, \\quad r' = r^* + \\Delta t\\, v_{rel}', \\quad
    h_{k+1}(a) = \\|r'\\|^2 - D^2 + \\alpha\\, r'^\\top v_{rel}'.

Action ``a`` is safe when ``h_{k+1}(a) >= (1 - gamma) h_k`` for **every** intruder in view;
its *worst slack* is ``min_k [h_{k+1}(a) - (1 - gamma) h_k]`` (``+inf`` with no intruder).

**Selection and tie-breaking.** If some action is safe: the safe action closest to the
nominal one (``|a - a_nom|``), so a safe nominal action is never overridden; two safe actions
equally close (only when ``a_nom = hold`` is unsafe and both others are safe) are separated
by the larger worst slack, then by preferring decelerate. If none is safe (*infeasible*):
the least-violating action, the largest worst slack; ties go to the action closest to the
nominal one, then to decelerate. Rows of inactive aircraft keep the nominal code and are
never counted as overridden or infeasible.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from uas_sep_env.bounds import PAPER_BOUNDS, GNSSBounds
from uas_sep_env.constants import STEP_S
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.simulator.dynamics import SPEED_CHANGE_OF_CODE, next_speed

from .barrier import barrier_xy
from .fused import cbf_slack_fused, decide_fused, paper_worst_case_fused, use_fused
from .pairs import PairList, SlotIndex, as_rows, flat_active, read_pairs
from .params import Parameter
from .worst_case import WorstCaseState, fused_covers, worst_case_state

__all__ = ["CBFDecision", "predicted_barrier", "cbf_slack", "select_action", "decide_codes", "cbf_assessment",
           "cbf_filter"]


@dataclass(frozen=True)
class CBFDecision:
    """One filtering decision per aircraft.

    Attributes:
        action: ``(..., N)`` long, filtered action codes {0, 1, 2}.
        nominal_action: ``(..., N)`` long, the policy's codes.
        overridden: ``(..., N)`` bool, ``action != nominal_action`` (active rows only).
        infeasible: ``(..., N)`` bool, no action satisfied the condition (active rows only).
        min_barrier: ``(..., N)`` ``min_k h_k(s*)`` in m^2 (``+inf`` without an intruder in
            view or for inactive rows).
        slack: ``(..., N, 3)`` worst slack per action code (m^2).
        active: ``(..., N)`` bool, the rows that were decisions.
    """

    action: torch.Tensor
    nominal_action: torch.Tensor
    overridden: torch.Tensor
    infeasible: torch.Tensor
    min_barrier: torch.Tensor
    slack: torch.Tensor
    active: torch.Tensor


def _speed_change(own_speed: torch.Tensor) -> torch.Tensor:
    """``(3, Q)`` actual own speed change ``clip(v*_i + 2.57 a, 7.5, 36) - v*_i`` per code,
    for the ``(Q,)`` worst-case own speeds of the pairs."""
    change = own_speed.new_tensor(SPEED_CHANGE_OF_CODE).unsqueeze(-1)
    return next_speed(own_speed, change) - own_speed


def predicted_barrier(state: WorstCaseState, alpha_s: Parameter,
                      step_s: float = STEP_S) -> torch.Tensor:
    """``h_{k+1}(a)`` for the three action codes, ``(..., N, 3, K)`` in m^2 (``nan`` in empty
    slots), evaluated directly at the predicted state (the reference for :func:`cbf_slack`).

    Args:
        state: Worst-case state ``s*`` of rows ``(..., N, F)``.
        alpha_s: Barrier weight (s), number or tensor of the batch shape ``(...)``.
        step_s: Prediction horizon ``dt``.
    """
    pairs = state.pairs
    alpha = pairs.pair_parameter(alpha_s, "alpha_s")
    own = pairs.gather_row(state.row_speed)
    own_next = own + _speed_change(own)                                             # (3, Q)
    vx, vy = pairs.relative_velocity(own_next, state.intruder_speed)
    rx, ry = state.r_east + step_s * vx, state.r_north + step_s * vy
    h = barrier_xy(rx, ry, vx, vy, alpha)                                           # (3, Q)
    return pairs.dense(h.T, float("nan")).movedim(-1, -2)


def cbf_slack(state: WorstCaseState, alpha_s: Parameter, gamma: Parameter,
              step_s: float = STEP_S) -> torch.Tensor:
    """Worst slack ``min_k [h_{k+1}(a) - (1 - gamma) h_k]`` per action code, ``(..., N, 3)``;
    ``+inf`` for rows without an intruder in view (every action is safe there).

    With ``u = v*_rel``, ``A = r* + dt u``, ``q = d_i`` and ``Delta(a)`` the own speed change
    of code ``a``, the predicted barrier is the exact quadratic
    ``h_{k+1}(a) = c0 + c1 Delta + c2 Delta^2`` with ``c0 = |A|^2 - D^2 + alpha A.u``,
    ``c1 = (2 dt + alpha) A.q + alpha dt q.u``, ``c2 = dt^2 + alpha dt`` (``|q| = 1``): the
    expansion of :func:`~uas_sep_env.filters.barrier.barrier_xy` at ``r' = A + dt Delta q``,
    ``v' = u + Delta q``, so the per-pair work is done once for all three actions
    (:func:`predicted_barrier` evaluates it directly; the tests check they agree).
    """
    pairs = state.pairs
    alpha = pairs.pair_parameter(alpha_s, "alpha_s")
    gamma_q = pairs.pair_parameter(gamma, "gamma")
    own = pairs.gather_row(state.row_speed)
    ux, uy = pairs.relative_velocity(own, state.intruder_speed)
    ax, ay = state.r_east + step_s * ux, state.r_north + step_s * uy
    ci, si = pairs.own_direction
    a_q = ax * ci + ay * si
    c0 = barrier_xy(ax, ay, ux, uy, alpha) - (1.0 - gamma_q) * state.pair_barrier
    c1 = (2.0 * step_s + alpha) * a_q + (alpha * step_s) * (ci * ux + si * uy)
    c2 = step_s * step_s + alpha * step_s
    change = _speed_change(own)                                                    # (3, Q)
    slack = c0 + change * (c1 + change * c2)
    # One flat segment-min over (row, code) cells (a 2-d scatter along dim 1 is ~5x slower).
    cells = (pairs.row.unsqueeze(-1) * 3 + torch.arange(3, device=slack.device)).reshape(-1)
    worst = slack.new_full((pairs.num_rows * 3,), float("inf"))
    worst = worst.scatter_reduce(0, cells, slack.T.reshape(-1), reduce="amin", include_self=True)
    return pairs.dense_rows(worst.view(pairs.num_rows, 3))


def select_action(slack: torch.Tensor, nominal_action: torch.Tensor, active: torch.Tensor,
                  fallback: str = "least_violating", kernel: str = "auto"
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """Pick the filtered code per aircraft from the worst slacks (rule in module docstring).

    Args:
        slack: ``(..., N, 3)`` worst slack per code (an action is safe when its slack >= 0).
        nominal_action: ``(..., N)`` integer codes {0, 1, 2}.
        active: ``(..., N)`` bool; inactive rows keep the nominal code.
        fallback: With no safe action, ``"least_violating"`` (Algorithm 1: the largest
            slack) or ``"nominal"`` (keep the policy's action: nothing is certified).
        kernel: ``"auto"``, ``"torch"`` or ``"fused"`` (one CPU pass; the same choice).

    Returns:
        ``(action (..., N) long, infeasible (..., N) bool)``.
    """
    nominal = nominal_action.long()
    if _choice_fused(slack, nominal, active, fallback, kernel):
        action, _, infeasible = decide_fused(slack, nominal, active if active.dtype == torch.bool else active.bool(),
                                             fallback == "least_violating")
        return action, infeasible
    # Elementwise over the three codes (reductions over a length-3 axis are slow on CPU).
    s0, s1, s2 = slack.unbind(-1)
    safe0, safe1, safe2 = s0 >= 0, s1 >= 0, s2 >= 0
    feasible = safe0 | safe1 | safe2
    if fallback == "nominal":
        m0, m1, m2 = safe0, safe1, safe2
    else:
        best = torch.maximum(torch.maximum(s0, s1), s2)
        # Codes admissible for the choice: the safe ones, else those of the least violation.
        m0 = torch.where(feasible, safe0, s0 == best)
        m1 = torch.where(feasible, safe1, s1 == best)
        m2 = torch.where(feasible, safe2, s2 == best)
    # Preference order by nominal code: nominal first, then nearer, then (for the two
    # neighbours of hold) the larger slack, then decelerate.
    side = torch.where(s2 > s0, 2, 0)
    first = nominal
    second = torch.where(nominal == 1, side, 1)
    third = torch.where(nominal == 0, 2, torch.where(nominal == 2, 0, 2 - side))

    def admissible(code: torch.Tensor) -> torch.Tensor:
        return torch.where(code == 0, m0, torch.where(code == 1, m1, m2))

    action = torch.where(admissible(first), first,
                         torch.where(admissible(second), second,
                                     torch.where(admissible(third), third, nominal)))
    action = torch.where(active, action, nominal)
    return action, active & ~feasible


def decide_codes(slack: torch.Tensor, nominal_action: torch.Tensor, active: torch.Tensor,
                 fallback: str = "least_violating", kernel: str = "auto"
                 ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`select_action` and the override mask (an active aircraft's code changed), in
    one pass where fused.

    Returns:
        ``(action (..., N) long, overridden (..., N) bool, infeasible (..., N) bool)``.
    """
    nominal = nominal_action.long()
    active = active if active.dtype == torch.bool else active.bool()
    if _choice_fused(slack, nominal, active, fallback, kernel):
        return decide_fused(slack, nominal, active, fallback == "least_violating")
    action, infeasible = select_action(slack, nominal, active, fallback, kernel="torch")
    return action, active & (action != nominal), infeasible


def _choice_fused(slack: torch.Tensor, nominal: torch.Tensor, active: torch.Tensor, fallback: str,
                  kernel: str) -> bool:
    """Check ``fallback``; whether the code choice runs the fused kernel (``kernel``, and the
    inputs are rows it takes: ``(..., N, 3)`` slack beside ``(..., N)`` codes and mask on one
    device)."""
    if fallback not in ("least_violating", "nominal"):
        raise ValueError(f"unknown fallback {fallback!r}; choose 'least_violating' or 'nominal'")
    same_rows = slack.shape[:-1] == nominal.shape == active.shape and slack.shape[-1:] == (3,)
    return use_fused(kernel, slack, covered=same_rows and nominal.device == slack.device == active.device)


def cbf_assessment(layout: ObservationLayout, observation: torch.Tensor, R_max: Parameter, *,
                   bounds: GNSSBounds = PAPER_BOUNDS, alpha_s: Parameter = 5.0,
                   gamma: Parameter = 0.2, solver: str = "paper",
                   active: torch.Tensor | None = None, step_s: float = STEP_S,
                   pairs: PairList | None = None, own_R_max: torch.Tensor | None = None,
                   intruder_R_max: torch.Tensor | None = None, index: SlotIndex | None = None,
                   kernel: str = "auto") -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The action-independent part of Algorithm 1 (arguments as for :func:`cbf_filter`;
    per-aircraft bounds ``own_R_max`` / ``intruder_R_max`` as for
    :func:`~uas_sep_env.filters.worst_case.worst_case_state`; ``index`` and ``kernel`` as
    for :func:`~uas_sep_env.filters.worst_case.worst_case_observation`).

    Returns:
        ``(slack (..., N, 3), min_barrier (..., N), active (..., N))``: worst slack per action
        code, ``min_k h_k(s*)`` (``inf`` without an intruder in view or for inactive rows)
        and the mask of rows that are decisions.
    """
    if use_fused(kernel, as_rows(observation, layout), fused_covers(solver, bounds, own_R_max, intruder_R_max),
                 (R_max, alpha_s, gamma)):
        rows = observation.contiguous()
        worst = paper_worst_case_fused(layout, rows, R_max, bounds.kappa_pos_m, bounds.kappa_speed_mps,
                                       alpha_s, pairs, index, write=False)
        slack, least = cbf_slack_fused(worst, rows.shape[:-2], rows, alpha_s, gamma, step_s)
        shape = rows.shape[:-1]
        decisions = (flat_active(active, rows).view(shape) if active is not None
                     else rows[..., layout.own_index("speed")] != 0)
        return slack.view(*shape, 3), least.view(shape), decisions
    if pairs is None and index is not None:
        pairs = read_pairs(layout, observation, active, index)
    state = worst_case_state(layout, observation, R_max, bounds=bounds, alpha_s=alpha_s,
                             solver=solver, active=active, pairs=pairs, own_R_max=own_R_max,
                             intruder_R_max=intruder_R_max)
    slack = cbf_slack(state, alpha_s, gamma, step_s)
    active_rows = state.pairs.dense_rows(state.pairs.active)
    # min_barrier is +inf for rows without pairs, which includes every inactive row.
    return slack, state.min_barrier, active_rows


def cbf_filter(layout: ObservationLayout, observation: torch.Tensor, nominal_action: torch.Tensor,
               R_max: Parameter, *, bounds: GNSSBounds = PAPER_BOUNDS, alpha_s: Parameter = 5.0,
               gamma: Parameter = 0.2, solver: str = "paper", active: torch.Tensor | None = None,
               step_s: float = STEP_S, kernel: str = "auto") -> CBFDecision:
    """Algorithm 1 for every aircraft of a batch.

    Args:
        layout: Observation layout.
        observation: ``(..., N, layout.size)`` rows the policy saw.
        nominal_action: ``(..., N)`` codes {0, 1, 2} proposed by the policy.
        R_max, bounds, alpha_s, solver: worst-case state parameters
            (:func:`~uas_sep_env.filters.worst_case.worst_case_state`).
        gamma: Barrier decay rate in (0, 1), number or batch tensor.
        active: Optional ``(..., N)`` mask (inferred from the own speed when omitted).
        step_s: Prediction horizon.
        kernel: ``"auto"``, ``"torch"`` or ``"fused"`` (:mod:`~uas_sep_env.filters.fused`).
    """
    slack, min_barrier, active_rows = cbf_assessment(
        layout, observation, R_max, bounds=bounds, alpha_s=alpha_s, gamma=gamma, solver=solver,
        active=active, step_s=step_s, kernel=kernel)
    nominal = nominal_action.to(device=observation.device, dtype=torch.long)
    action, infeasible = select_action(slack, nominal, active_rows, kernel=kernel)
    return CBFDecision(
        action=action, nominal_action=nominal, overridden=active_rows & (action != nominal),
        infeasible=infeasible, min_barrier=min_barrier, slack=slack, active=active_rows,
    )
