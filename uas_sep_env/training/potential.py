"""Potential-based shaping of the training reward by predicted conflicts.

The NMAC metric's signal is sparse: an NMAC is a rare event at the end of a closing that the
policy must have resolved tens of seconds earlier, when its speed changes (2.57 m/s a step)
still move the miss distance. :class:`ConflictPotential` gives that earlier signal without
changing what is optimal: the learner adds ``F = gamma Phi(o') - Phi(o)`` to each
aircraft's reward (Ng, Harada and Russell 1999: potential-based shaping leaves the optimal
policies unchanged; Devlin and Kudenko 2011: and the Nash equilibria of a stochastic game),
with ``Phi = 0`` after an aircraft's last step (its arrival) so the shaping telescopes to
``-Phi(o_0)`` over every flight. Evaluation never sees it.

For the own aircraft and each valid intruder slot of its observation row (relative position
``r = p_j - p_i``, relative velocity ``v = v_j - v_i``, both from the row), the constant-velocity
closest approach within the horizon ``H`` is at ``t* = clip(-r.v / |v|^2, 0, H)`` with miss
distance ``d* = |r + v t*|``, and

``Phi(o) = -weight * sum_j max(0, 1 - d*_j / radius_m) * (1 - t*_j / H)``:

zero for intruders predicted to pass wide, growing as a predicted conflict nears.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from uas_sep_env.layout import ObservationLayout
from uas_sep_env.validation import check_nonnegative, check_positive

__all__ = ["ConflictPotential", "shaped_reward"]


@dataclass(frozen=True)
class ConflictPotential:
    """The conflict potential ``Phi`` of observation rows (see the module docstring).

    Args:
        weight: Scale of the potential (>= 0; 0 switches the shaping off).
        radius_m: Miss distance at and beyond which a predicted approach costs nothing (> 0).
        horizon_s: Look-ahead ``H`` of the closest-approach prediction (> 0).
    """

    weight: float
    radius_m: float = 200.0
    horizon_s: float = 60.0

    def __post_init__(self) -> None:
        check_nonnegative(self.weight, "conflict_shaping_weight")
        check_positive(self.radius_m, "conflict_shaping_radius_m")
        check_positive(self.horizon_s, "conflict_shaping_horizon_s")

    def __call__(self, rows: torch.Tensor, layout: ObservationLayout) -> torch.Tensor:
        """``Phi`` of ``(..., F)`` rows in the documented layout, shape ``(...)`` (<= 0)."""
        own, intruders = layout.split(rows)
        speed, heading = own[..., layout.own_index("speed")], own[..., layout.own_index("heading")]
        col = layout.intruder_index
        r_e, r_n = intruders[..., col("rel_east")], intruders[..., col("rel_north")]
        v_j, psi_j = intruders[..., col("speed")], intruders[..., col("heading")]
        v_e = v_j * torch.cos(psi_j) - (speed * torch.cos(heading)).unsqueeze(-1)
        v_n = v_j * torch.sin(psi_j) - (speed * torch.sin(heading)).unsqueeze(-1)
        closing = -(r_e * v_e + r_n * v_n) / (v_e * v_e + v_n * v_n).clamp(min=1e-6)
        t_star = closing.clamp(0.0, self.horizon_s)
        miss = torch.hypot(r_e + v_e * t_star, r_n + v_n * t_star)
        severity = (1.0 - miss / self.radius_m).clamp(min=0.0) * (1.0 - t_star / self.horizon_s)
        valid = intruders[..., col("valid")] > 0.5
        return -self.weight * torch.where(valid, severity, 0.0).sum(-1)


def shaped_reward(reward: torch.Tensor, potential: torch.Tensor, next_potential: torch.Tensor,
                  terminated: torch.Tensor, active: torch.Tensor, gamma: float) -> torch.Tensor:
    """``reward + gamma Phi(o') - Phi(o)`` where ``active`` (else ``reward``), with
    ``Phi(o') = 0`` where ``terminated`` (the aircraft's last step).

    Args:
        reward, terminated, active: ``(..., 1)`` per-aircraft reward and flags.
        potential, next_potential: ``(...)`` ``Phi`` of the observation and the next one.
        gamma: The discount the returns use (in [0, 1]).
    """
    if not 0.0 <= gamma <= 1.0 or math.isnan(gamma):
        raise ValueError(f"gamma must be in [0, 1], got {gamma!r}")
    ahead = torch.where(terminated.squeeze(-1), 0.0, next_potential)
    shaping = (gamma * ahead - potential).unsqueeze(-1).to(reward.dtype)
    return torch.where(active, reward + shaping, reward)
