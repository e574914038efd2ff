"""The default reward and cost of a step fused into one CPU pass (numba).

:func:`reward_and_cost` computes what :class:`uas_sep_env.reward.SeparationReward` and
:class:`uas_sep_env.cost.NMACCost` compute with ~20 torch operators over ``(B, N)`` tables,
rounding as torch's CPU kernels do: every coefficient is a Python double converted once to
the state's dtype (torch casts a scalar operand to the tensor's dtype before the operation),
every operation is rounded on its own (no fused multiply-add), and the optional terms are
skipped exactly where the torch functions skip them. ``tests/test_outcome_kernel.py`` checks
equality on random outcomes and whole episodes. The torch functions stay the definition; any
other reward or cost function (a subclass included) takes them.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from uas_sep_env.constants import CRUISE_SPEED_MPS, NMAC_DISTANCE_M
from uas_sep_env.cost import NMACCost
from uas_sep_env.reward import SeparationReward
from uas_sep_env.simulator.sensing_kernel import AVAILABLE, numba

__all__ = ["OutcomeCoefficients", "coefficients", "reward_and_cost"]

_DTYPES = {torch.float32: np.float32, torch.float64: np.float64}


class OutcomeCoefficients(NamedTuple):
    """The default reward's and cost's parameters in the state's dtype.

    Attributes:
        reward: ``(12,)`` nmac distance, conflict radius, radius - nmac distance, nmac
            penalty, conflict penalty (both negated), speed-change penalty, entry penalty,
            slow weight, fast weight, cruise speed, 1 where any speed term is on, and 1.
        cost: ``(4,)`` half the NMAC cost, proximity radius, proximity cost, and 1 where the
            proximity term is on.
    """

    reward: np.ndarray
    cost: np.ndarray


def coefficients(reward_fn: object, cost_fn: object, dtype: torch.dtype) -> OutcomeCoefficients | None:
    """The kernel's coefficients when ``reward_fn`` is exactly a :class:`SeparationReward`
    and ``cost_fn`` exactly an :class:`NMACCost` (subclasses may override ``__call__``) in
    float32 or float64 and numba is installed; else ``None`` (the torch functions apply)."""
    kind = _DTYPES.get(dtype)
    if (not AVAILABLE or kind is None or type(reward_fn) is not SeparationReward
            or type(cost_fn) is not NMACCost):
        return None
    r, c = reward_fn, cost_fn
    speed_terms = bool(r.slow_flight_weight or r.fast_flight_weight)
    reward = np.array([NMAC_DISTANCE_M, r.conflict_radius_m, r.conflict_radius_m - NMAC_DISTANCE_M,
                       -r.nmac_penalty, -r.conflict_penalty, r.speed_change_penalty,
                       r.nmac_entry_penalty, r.slow_flight_weight, r.fast_flight_weight,
                       CRUISE_SPEED_MPS, float(speed_terms), 1.0], dtype=np.float64).astype(kind)
    proximity = c.proximity_radius_m is not None and bool(c.proximity_cost)
    cost = np.array([0.5 * c.nmac_cost, c.proximity_radius_m if proximity else 0.0, c.proximity_cost,
                     float(proximity)], dtype=np.float64).astype(kind)
    return OutcomeCoefficients(reward, cost)


def _reward_and_cost(nearest, change, acted, speed, nmac_started, nmac_count, arrived, w,
                     c):  # pragma: no cover - compiled by numba
    rows, n = nearest.shape
    # Every constant in the state's dtype: numba widens a float32 mixed with an int or a
    # float64 to float64, which would round differently from torch.
    zero = w[0] - w[0]
    one = w[11]
    reward = np.empty((rows, n), nearest.dtype)
    cost = np.empty((rows, n), nearest.dtype)
    entry = w[6] != zero
    speed_terms = w[10] != zero
    proximity = c[3] != zero
    any_cost = False
    for r in range(rows):
        for s in range(n):
            d = nearest[r, s]
            ramp = (w[1] - d) / w[2]
            ramp = min(max(ramp, zero), one)
            value = w[3] if d < w[0] else w[4] * ramp
            value = value - w[5] * abs(change[r, s])
            if entry:
                value = value - w[6] * (one if nmac_started[r, s] else zero)
            if speed_terms:
                offset = (speed[r, s] - w[9]) / w[9]
                off_cruise = w[7] * max(-offset, zero) + w[8] * max(offset, zero)
                value = value - (zero if arrived[r, s] else off_cruise)
            # count * c is exact in float64 (|count| < 2**29), so storing it rounds once, as
            # torch's product of the converted count does; read back in the state's dtype.
            cost[r, s] = nmac_count[r, s] * c[0]
            charge = cost[r, s]
            if proximity:
                charge = charge + c[2] * (one if d < c[1] else zero)
            flying = acted[r, s]
            reward[r, s] = value if flying else zero
            cost[r, s] = charge if flying else zero
            any_cost = any_cost or (flying and charge != zero)
    return reward, cost, any_cost


if AVAILABLE:
    _compiled = numba.njit(cache=True, nogil=True, boundscheck=False)(_reward_and_cost)
else:  # pragma: no cover
    _compiled = None


def reward_and_cost(coefficients: OutcomeCoefficients, nearest_m: np.ndarray, speed_change: np.ndarray,
                    acted: np.ndarray, speed_mps: np.ndarray, nmac_started: np.ndarray,
                    nmac_count: np.ndarray, arrived: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """The default reward and cost of one step (the fields of
    :class:`~uas_sep_env.reward.StepOutcome`, as ``(B, N)`` NumPy arrays).

    Args:
        coefficients: From :func:`coefficients` for the env's functions and dtype.
        nearest_m, speed_change, speed_mps: ``(B, N)`` in the coefficients' dtype.
        acted, nmac_started, arrived: ``(B, N)`` bool.
        nmac_count: ``(B, N)`` int64.

    Returns:
        ``(reward, cost, any_cost)``: new ``(B, N)`` arrays equal to the torch functions'
        results, and whether any cost is not zero.
    """
    if _compiled is None:  # pragma: no cover - coefficients() is None without numba
        raise RuntimeError("the fused outcome kernel needs numba (pip install numba)")
    return _compiled(nearest_m, speed_change, acted, speed_mps, nmac_started, nmac_count, arrived,
                     coefficients.reward, coefficients.cost)
