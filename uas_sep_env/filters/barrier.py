"""The separation barrier function (seed paper, "Control Barrier Function Preliminaries").

.. math::

    h = \\|r\\|^2 - D_{safe}^2 + \\alpha\\, r^\\top v_{rel}, \\qquad
    r = p_i - p_j, \\quad v_{rel} = v_i d_i - v_j d_j, \\quad
    d_k = (\\cos\\psi_k, \\sin\\psi_k)

with ``D_safe = 100 m`` (:data:`~uas_sep_env.constants.NMAC_DISTANCE_M`) and ``alpha`` in
seconds. ``h`` is in m^2; it is negative inside the NMAC disc or when the pair closes fast.
:func:`barrier_xy` is the one implementation (on east/north components, which is how the
filters store pairs); :func:`barrier` is the same on ``(..., 2)`` vectors.
"""

from __future__ import annotations

import torch

from uas_sep_env.constants import NMAC_DISTANCE_M
from uas_sep_env.layout import ObservationLayout

from .pairs import read_pairs
from .params import Parameter

__all__ = ["heading_vector", "relative_velocity", "barrier", "barrier_xy", "observation_barrier"]


def heading_vector(heading_rad: torch.Tensor) -> torch.Tensor:
    """``(..., 2)`` unit vectors ``(cos psi, sin psi)`` of headings ``(...)`` in rad."""
    return torch.stack([torch.cos(heading_rad), torch.sin(heading_rad)], dim=-1)


def relative_velocity(own_speed: torch.Tensor, own_heading: torch.Tensor,
                      speed: torch.Tensor, heading: torch.Tensor) -> torch.Tensor:
    """``v_rel = v_i d_i - v_j d_j`` in m/s.

    Args:
        own_speed, own_heading: ``(..., N)`` observer speed (m/s) and heading (rad).
        speed, heading: ``(..., N, K)`` intruder speeds and headings.

    Returns:
        ``(..., N, K, 2)``.
    """
    own = (own_speed.unsqueeze(-1) * heading_vector(own_heading)).unsqueeze(-2)
    return own - speed.unsqueeze(-1) * heading_vector(heading)


def barrier_xy(r_east: torch.Tensor, r_north: torch.Tensor, v_east: torch.Tensor,
               v_north: torch.Tensor, alpha_s: Parameter,
               d_safe_m: float = NMAC_DISTANCE_M) -> torch.Tensor:
    """``h = |r|^2 - D_safe^2 + alpha r.v_rel`` from components (m, m/s; broadcastable)."""
    return (r_east * r_east + r_north * r_north - d_safe_m**2
            + alpha_s * (r_east * v_east + r_north * v_north))


def barrier(r: torch.Tensor, v_rel: torch.Tensor, alpha_s: Parameter,
            d_safe_m: float = NMAC_DISTANCE_M) -> torch.Tensor:
    """``h = |r|^2 - D_safe^2 + alpha r.v_rel`` in m^2.

    Args:
        r: ``(..., 2)`` relative positions ``p_i - p_j`` in m.
        v_rel: ``(..., 2)`` relative velocities ``v_i d_i - v_j d_j`` in m/s.
        alpha_s: Closing-rate weight in s; a number or a tensor broadcastable to ``r.shape[:-1]``.
        d_safe_m: Separation standard.

    Returns:
        ``r.shape[:-1]``.
    """
    return barrier_xy(r[..., 0], r[..., 1], v_rel[..., 0], v_rel[..., 1], alpha_s, d_safe_m)


def observation_barrier(layout: ObservationLayout, observation: torch.Tensor,
                        alpha_s: Parameter, active: torch.Tensor | None = None) -> torch.Tensor:
    """Barrier of every (observer, slot) pair as observed, ``(..., N, K)``; ``+inf`` for
    invalid slots and inactive rows.

    Args:
        observation: ``(..., N, layout.size)`` rows.
        alpha_s: Number or tensor of the batch shape ``(...)``.
        active: Optional ``(..., N)`` mask (inferred from the own speed if omitted).
    """
    pairs = read_pairs(layout, observation, active)
    alpha = pairs.pair_parameter(alpha_s, "alpha_s")
    h = barrier_xy(pairs.r_east, pairs.r_north, *pairs.relative_velocity(), alpha)
    return pairs.dense(h, float("inf"))
