"""Discrete-time CBF action filter (seed paper, Algorithm 1), generalised to every intruder
in view.

At the worst-case state ``s*`` (:func:`~uas_sep_env.filters.worst_case.worst_case_state`),
for each action ``a in {-1, 0, +1}`` (codes 0, 1, 2) the next relative state is predicted
with the environment's own speed law (:func:`uas_sep_env.dynamics.next_speed`, one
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

from uas_sep_env.constants import STEP_S
from uas_sep_env.dynamics import SPEED_CHANGE_OF_CODE, next_speed
from uas_sep_env.layout import ObservationLayout

from .barrier import barrier, heading_vector
from .params import Parameter, per_aircraft, per_slot
from .worst_case import WorstCaseState, worst_case_state

__all__ = ["CBFDecision", "predicted_barrier", "cbf_slack", "select_action", "cbf_assessment",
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


def predicted_barrier(state: WorstCaseState, alpha_s: Parameter,
                      step_s: float = STEP_S) -> torch.Tensor:
    """``h_{k+1}(a)`` for the three action codes, ``(..., N, 3, K)`` in m^2.

    Args:
        state: Worst-case state ``s*`` of rows ``(..., N, F)``.
        alpha_s: Barrier weight (s), number or tensor of the batch shape ``(...)``.
        step_s: Prediction horizon ``dt``.
    """
    pairs = state.pairs
    change = torch.tensor(SPEED_CHANGE_OF_CODE, dtype=state.r.dtype, device=state.r.device)
    own_next = next_speed(state.own_speed.unsqueeze(-1), change)               # (..., N, 3)
    d_own = heading_vector(pairs.own_heading)[..., None, None, :]              # (..., N, 1, 1, 2)
    v_int = (state.speed.unsqueeze(-1) * heading_vector(pairs.heading)).unsqueeze(-3)
    v_rel = own_next[..., None, None] * d_own - v_int                          # (..., N, 3, K, 2)
    r_next = state.r.unsqueeze(-3) + step_s * v_rel
    alpha = per_slot(per_aircraft(alpha_s, state.r[..., 0, :], "alpha_s"), 2)
    return barrier(r_next, v_rel, alpha)


def cbf_slack(state: WorstCaseState, alpha_s: Parameter, gamma: Parameter,
              step_s: float = STEP_S) -> torch.Tensor:
    """Worst slack ``min_k [h_{k+1}(a) - (1 - gamma) h_k]`` per action code, ``(..., N, 3)``;
    ``+inf`` for rows without an intruder in view (every action is safe there)."""
    h_next = predicted_barrier(state, alpha_s, step_s)
    decay = 1.0 - per_slot(per_aircraft(gamma, state.r[..., 0, :], "gamma"), 2)
    current = torch.where(state.pairs.valid, state.barrier, 0.0).unsqueeze(-2)  # inf-free
    slack = h_next - decay * current
    return slack.masked_fill(~state.pairs.valid.unsqueeze(-2), float("inf")).min(-1).values


def select_action(slack: torch.Tensor, nominal_action: torch.Tensor,
                  active: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Pick the filtered code per aircraft from the worst slacks (rule in module docstring).

    Args:
        slack: ``(..., N, 3)`` worst slack per code.
        nominal_action: ``(..., N)`` integer codes {0, 1, 2}.
        active: ``(..., N)`` bool; inactive rows keep the nominal code.

    Returns:
        ``(action (..., N) long, infeasible (..., N) bool)``.
    """
    nominal = nominal_action.long()
    codes = torch.arange(3, device=slack.device)
    distance = (codes - nominal.unsqueeze(-1)).abs()                           # (..., N, 3)
    safe = slack >= 0
    feasible = safe.any(-1)
    # Safe: nearest to nominal, then largest slack, then the lowest code (argmax takes first).
    nearest = torch.where(safe, distance, 3).min(-1, keepdim=True).values
    choose_safe = torch.where(safe & (distance == nearest), slack, -torch.inf).argmax(-1)
    # Infeasible: largest slack, then nearest to nominal, then the lowest code.
    best = slack.max(-1, keepdim=True).values
    choose_least = torch.where(slack == best, distance, 3).argmin(-1)
    action = torch.where(feasible, choose_safe, choose_least)
    action = torch.where(active, action, nominal)
    return action, active & ~feasible


def cbf_assessment(layout: ObservationLayout, observation: torch.Tensor, R_max: Parameter,
                   kappa_pos_m: float = 60.0, kappa_speed_mps: float = 2.0,
                   alpha_s: Parameter = 5.0, gamma: Parameter = 0.2, solver: str = "paper",
                   active: torch.Tensor | None = None, step_s: float = STEP_S
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The action-independent part of Algorithm 1 (arguments as for :func:`cbf_filter`).

    Returns:
        ``(slack (..., N, 3), min_barrier (..., N), active (..., N))``: worst slack per action
        code, ``min_k h_k(s*)`` (``inf`` without an intruder in view or for inactive rows)
        and the mask of rows that are decisions.
    """
    state = worst_case_state(layout, observation, R_max, kappa_pos_m, kappa_speed_mps,
                             alpha_s, solver, active)
    slack = cbf_slack(state, alpha_s, gamma, step_s)
    active_rows = state.pairs.active
    return slack, state.min_barrier.masked_fill(~active_rows, float("inf")), active_rows


def cbf_filter(layout: ObservationLayout, observation: torch.Tensor, nominal_action: torch.Tensor,
               R_max: Parameter, kappa_pos_m: float = 60.0, kappa_speed_mps: float = 2.0,
               alpha_s: Parameter = 5.0, gamma: Parameter = 0.2, solver: str = "paper",
               active: torch.Tensor | None = None, step_s: float = STEP_S) -> CBFDecision:
    """Algorithm 1 for every aircraft of a batch.

    Args:
        layout: Observation layout.
        observation: ``(..., N, layout.size)`` rows the policy saw.
        nominal_action: ``(..., N)`` codes {0, 1, 2} proposed by the policy.
        R_max, kappa_pos_m, kappa_speed_mps, alpha_s, solver: worst-case state parameters
            (:func:`~uas_sep_env.filters.worst_case.worst_case_state`).
        gamma: Barrier decay rate in (0, 1), number or batch tensor.
        active: Optional ``(..., N)`` mask (inferred from non-zero rows when omitted).
        step_s: Prediction horizon.
    """
    slack, min_barrier, active_rows = cbf_assessment(
        layout, observation, R_max, kappa_pos_m, kappa_speed_mps, alpha_s, gamma, solver,
        active, step_s)
    nominal = nominal_action.to(device=observation.device, dtype=torch.long)
    action, infeasible = select_action(slack, nominal, active_rows)
    return CBFDecision(
        action=action, nominal_action=nominal, overridden=active_rows & (action != nominal),
        infeasible=infeasible, min_barrier=min_barrier, slack=slack, active=active_rows,
    )
