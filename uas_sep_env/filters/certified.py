r"""The certified action filter's math: a separation lower bound over the whole uncertainty set.

For each first code ``a`` and backup ``b`` (the plan ``(a, b)`` of
:mod:`uas_sep_env.filters.plan_kernel`: ``a`` for one step, then ``b`` held, the own speed by
the environment's law) and each intruder ``j`` in view, with ``r = p_i - p_j``:

* **nominal track** from the observation itself (the centre of ``U(o, R_max)``):
  ``r̄(t) = r~ + S̄(t) d_i - t v~_j d_j``, ``S̄`` the own distance flown under the plan from
  the observed speed ``v~_i``, piecewise linear in continuous time (the own speed is constant
  within each step, as the simulator moves aircraft);
* **error radius**: for every true state in ``U(o, R_max)`` (positions within
  ``delta_p = R kappa_p`` per axis, speeds within ``delta_v = R kappa_v``, headings exact)
  and an intruder at constant velocity, the true relative position is
  ``r(t) = r̄(t) + e_p + dS_i(t) d_i - dS_j(t) d_j`` with ``e_p`` in the box of half-width
  ``delta_p,i + delta_p,j`` (so ``|e_p| <= sqrt(2) (delta_p,i + delta_p,j)``),
  ``|dS_i(t)| <= delta_v,i t`` (the speed law ``v -> clip(v + c, 7.5, 36)`` is
  non-expansive, so a speed error never grows) and ``dS_j(t) = t dv_j``, ``|dv_j| <=
  delta_v,j``; over the four corners ``|dS_i d_i - dS_j d_j| <= e_v t`` with
  ``e_v = sqrt(delta_v,i^2 + delta_v,j^2 + 2 delta_v,i delta_v,j |d_i . d_j|)`` (with
  ``intruder_model="one_change"`` the intruder's interval widened by one action:
  ``delta_v,j + 2.57``);
* **lower bound**: ``|r(t)| >= |r̄(t)| - e_p - e_v t`` (triangle inequality), bounded from
  below in closed form on each linear piece of ``r̄`` over continuous ``t in [0, H dt]``:
  exactly on the final constant-speed stretch
  (:func:`~uas_sep_env.filters.plan_kernel.segment_lower_bound`), within ``e_v dt`` on each
  step while the speed changes (:func:`~uas_sep_env.filters.plan_kernel.lower_bound_on_step`).

A plan is **certified** when its bound is at least ``D_safe`` for **every** intruder in view
(one plan for all of them); a code is certified when one of its three plans is. The slack of
code ``a`` is ``max_b min_j LB_ab,j - D_safe`` (m; ``+inf`` with no intruder in view), so the
least-violating fallback applies the code with the largest certified lower bound. See
docs/filters.md, "Certified action filter", for the theorem and its assumptions.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch

from uas_sep_env.bounds import GNSSBounds
from uas_sep_env.constants import NMAC_DISTANCE_M, SPEED_STEP_MPS, STEP_S

from . import plan_kernel
from .pairs import PairList
from .params import Parameter
from .predictive import plan_pairs, speed_law

__all__ = ["INTRUDER_MODELS", "CertifiedAssessment", "speed_error_rate", "plan_errors", "certified_assessment"]

INTRUDER_MODELS: tuple[str, ...] = ("constant_velocity", "one_change")
"""Intruder motion the certificate assumes over the horizon: ``"constant_velocity"`` (the
observed velocity, within the speed bound), or ``"one_change"`` (the intruder may change its
speed by one action, 2.57 m/s, at the decision time and then holds it: every aircraft of the
environment moves at constant velocity within a step, so the first step's certificate then
holds whatever the intruder commands)."""


class CertifiedAssessment(NamedTuple):
    """Per row and first code (``(R, 3)`` over the pair list's flat rows).

    Attributes:
        slack: ``max_b min_j LB_ab,j - D_safe`` (m), ``+inf`` without an intruder in view.
        backup: The maximising backup code ``b`` (ties: hold, then decelerate).
    """

    slack: torch.Tensor
    backup: torch.Tensor


def _rates(pairs: PairList, R_max: Parameter, values: torch.Tensor | None, per_row: bool) -> float | np.ndarray:
    """``(Q,)`` float64 bound rate of the observer (``per_row``) or of the intruder of each pair,
    or one number when it is the same for every pair (``R_max`` a number or a 0-d tensor, no
    per-aircraft bounds); either way rounded to the rows' dtype first."""
    like = pairs.r_east
    if values is None:
        rate = pairs.pair_parameter(R_max, "R_max")
        if not isinstance(rate, torch.Tensor) or rate.ndim == 0:
            return float(torch.as_tensor(rate, dtype=like.dtype))
        return _float64(rate.to(like.dtype))
    values = values.to(device=like.device, dtype=like.dtype)
    if per_row:
        return _float64(values.reshape(-1).index_select(0, pairs.row))
    return _float64(values.reshape(-1).index_select(0, pairs.row * pairs.num_slots + pairs.slot))


def _float64(x: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(x.detach().cpu().numpy(), dtype=np.float64)


def _array(value: float | np.ndarray, count: int) -> np.ndarray:
    if isinstance(value, np.ndarray):
        return np.ascontiguousarray(value, dtype=np.float64)
    return np.full(count, value)


def speed_error_rate(dvi: float | np.ndarray, dvj: float | np.ndarray, cos_gap: np.ndarray) -> np.ndarray:
    """``e_v = sqrt(dv_i^2 + dv_j^2 + 2 dv_i dv_j |d_i . d_j|)`` (m/s), float64, in the order of
    operations of the compiled twin the sensing pass calls
    (:func:`uas_sep_env.filters.plan_kernel.error_radii`), so both give the same bits (NumPy's
    square root is correctly rounded, as the kernel's is)."""
    return np.sqrt(dvi * dvi + dvj * dvj + 2.0 * dvi * dvj * cos_gap)


def plan_errors(pairs: PairList, R_max: Parameter, bounds: GNSSBounds, own_R_max: torch.Tensor | None = None,
                intruder_R_max: torch.Tensor | None = None, intruder_change_mps: float = 0.0
                ) -> plan_kernel.PlanErrors:
    """The error radii of every pair (module docstring): ``sqrt(2) (delta_p,i + delta_p,j)`` (m)
    and ``e_v`` (m/s), from ``R_max`` (number or per-batch-row tensor) or the per-aircraft
    bounds ``own_R_max (..., N)`` / ``intruder_R_max (..., N, K)``; ``intruder_change_mps``
    widens the intruder's speed interval (``"one_change"``: one action). The arithmetic is in
    float64 NumPy, on numbers where a rate is the same for every pair (the same roundings as
    on arrays); ``|d_i . d_j| = |cos psi_i cos psi_j + sin psi_i sin psi_j|`` from the pairs'
    directions in the rows' dtype.

    Raises:
        ValueError: heading uncertainty (``bounds.kappa_heading_rad > 0``): the bound assumes
            exact headings.
    """
    if bounds.kappa_heading_rad > 0:
        raise ValueError(f"the certified filter assumes exact headings; got bounds.kappa_heading_rad = "
                         f"{bounds.kappa_heading_rad} (use 0)")
    ri = _rates(pairs, R_max, own_R_max, True)
    rj = _rates(pairs, R_max, intruder_R_max, False)
    position = math.sqrt(2.0) * (ri + rj) * bounds.kappa_pos_m
    dvi, dvj = ri * bounds.kappa_speed_mps, rj * bounds.kappa_speed_mps + intruder_change_mps
    (ci, si), (cj, sj) = (tuple(_float64(x) for x in d) for d in (pairs.own_direction, pairs.direction))
    speed = speed_error_rate(dvi, dvj, np.abs(ci * cj + si * sj))
    count = pairs.row.shape[0]
    return plan_kernel.PlanErrors(_array(position, count), _array(speed, count))


def certified_assessment(pairs: PairList, R_max: Parameter, *, horizon_s: int, bounds: GNSSBounds,
                         d_safe_m: float = NMAC_DISTANCE_M, intruder_model: str = "constant_velocity",
                         own_R_max: torch.Tensor | None = None, intruder_R_max: torch.Tensor | None = None,
                         step_s: float = STEP_S) -> CertifiedAssessment:
    """Certified slack and backup per row and first code of the observed pairs (module
    docstring), computed by the compiled kernel on the CPU (results back on the pairs' device).

    Raises:
        RuntimeError: numba is not installed (the certificate has no torch implementation).
        ValueError: an unknown ``intruder_model``, or heading uncertainty.
    """
    if intruder_model not in INTRUDER_MODELS:
        raise ValueError(f"unknown intruder_model {intruder_model!r}; choose one of {INTRUDER_MODELS}")
    if not plan_kernel.AVAILABLE:
        raise RuntimeError("the certified filter needs numba (pip install numba)")
    change = SPEED_STEP_MPS if intruder_model == "one_change" else 0.0
    errors = plan_errors(pairs, R_max, bounds, own_R_max, intruder_R_max, change)
    kernel_pairs = plan_pairs(pairs.row, pairs.r_east, pairs.r_north, pairs.own_speed, pairs.speed,
                              (*pairs.own_direction, *pairs.direction))
    rows = pairs.num_rows
    slack = np.full((rows, 3), np.inf)
    backup = np.ones((rows, 3), dtype=np.int64)
    plans = np.empty(plan_kernel.NUM_PLANS)
    plan_kernel.certified_rows(kernel_pairs, errors, speed_law(horizon_s, step_s), float(d_safe_m), plans, slack,
                               backup)
    device = pairs.r_east.device
    return CertifiedAssessment(torch.from_numpy(slack).to(device), torch.from_numpy(backup).to(device))
