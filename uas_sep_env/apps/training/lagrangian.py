"""PPO-Lagrangian pieces: the learned Lagrange multiplier, the cost critic's GAE and the
penalised advantage (``uas-sep train --cost-limit C``).

The constrained problem is ``max_pi J_r(pi)`` subject to ``J_c(pi) <= C``, with ``J_c`` the
expected *episode* cost (team sum of :mod:`uas_sep_env.cost`: the NMAC count under the
default cost) and ``C`` the cost limit. Its Lagrangian ``J_r - lambda (J_c - C)`` is solved
by alternating (as OmniSafe's ``PPOLag`` and Safety-Starter-Agents' ``ppo_lagrangian`` do):

* **multiplier step** (projected gradient ascent on ``lambda``, once per iteration, from the
  mean cost of the episodes that ended in that iteration's rollout)::

      lambda <- clip(lambda + lr_lambda * (J_c_hat - C), 0, lambda_max)

* **policy step**: PPO's clipped objective with the advantage

      A = (A_r - lambda * A_c) / (1 + lambda)

  where ``A_r`` is the standardised reward advantage, ``A_c`` the centred (not rescaled, so
  ``lambda`` keeps its meaning in cost units) cost advantage, both from GAE over ``(B, T, N)``
  with their own critics; dividing by ``1 + lambda`` keeps the step size bounded as
  ``lambda`` grows.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from tensordict.nn import TensorDictModule
from torchrl.objectives.value import GAE

from uas_sep_env.keys import AGENT_DONE_KEY, AGENT_TERMINATED_KEY, AGENTS, COST_KEY

__all__ = [
    "COST_ADVANTAGE",
    "COST_TARGET",
    "COST_VALUE",
    "LagrangeMultiplier",
    "cost_estimator",
    "penalized_advantage",
]

COST_VALUE = (AGENTS, "cost_value")
"""``(B, N, 1)`` cost critic output (expected discounted future cost of the aircraft)."""
COST_ADVANTAGE = (AGENTS, "cost_advantage")
COST_TARGET = (AGENTS, "cost_value_target")


class LagrangeMultiplier:
    """The multiplier ``lambda >= 0`` of the episode-cost constraint ``J_c <= cost_limit``.

    Args:
        cost_limit: ``C``, the episode-cost limit (>= 0; team cost, NMAC/episode by default).
        init: Initial ``lambda`` (>= 0).
        lr: Step size of the ascent (> 0): ``lambda`` moves by ``lr`` per unit of cost
            above (or below) the limit.
        upper_bound: Largest ``lambda`` (``None``: unbounded).
    """

    def __init__(self, cost_limit: float, init: float = 0.0, lr: float = 0.05,
                 upper_bound: float | None = None) -> None:
        for name, value in (("cost_limit", cost_limit), ("init", init)):
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if not math.isfinite(lr) or lr <= 0:
            raise ValueError(f"lr must be a finite number > 0, got {lr!r}")
        if upper_bound is not None and (not math.isfinite(upper_bound) or upper_bound < init):
            raise ValueError(f"upper_bound must be None or a finite number >= init={init}, got {upper_bound!r}")
        self.cost_limit = float(cost_limit)
        self.lr = float(lr)
        self.upper_bound = upper_bound
        self.value = float(init)

    def update(self, episode_cost: float | None) -> float:
        """One ascent step from the measured mean episode cost; ``None`` or NaN (no episode
        ended) keeps ``lambda``. Returns the new ``lambda``."""
        if episode_cost is None or math.isnan(episode_cost):
            return self.value
        value = max(0.0, self.value + self.lr * (float(episode_cost) - self.cost_limit))
        if self.upper_bound is not None:
            value = min(value, self.upper_bound)
        self.value = value
        return value

    def state_dict(self) -> dict[str, Any]:
        return {"value": self.value}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        value = float(state["value"])
        if not math.isfinite(value) or value < 0:
            raise ValueError(f"saved Lagrange multiplier must be finite and >= 0, got {value!r}")
        self.value = value


def penalized_advantage(reward_advantage: torch.Tensor, cost_advantage: torch.Tensor,
                        multiplier: float) -> torch.Tensor:
    """``(A_r - lambda A_c) / (1 + lambda)`` over flat ``(M, 1)`` aircraft-steps: ``A_r``
    standardised, ``A_c`` centred (see the module docstring)."""
    a_r = (reward_advantage - reward_advantage.mean()) / (reward_advantage.std() + 1e-8)
    a_c = cost_advantage - cost_advantage.mean()
    return (a_r - multiplier * a_c) / (1.0 + multiplier)


def cost_estimator(cost_critic: TensorDictModule, gamma: float, lmbda: float) -> GAE:
    """GAE of the per-aircraft cost with the cost critic: writes :data:`COST_ADVANTAGE` and
    :data:`COST_TARGET` into a ``(B, T, N)`` rollout (per-aircraft ``done``/``terminated``,
    as for the reward)."""
    estimator = GAE(gamma=gamma, lmbda=lmbda, value_network=cost_critic, deactivate_vmap=True)
    estimator.set_keys(reward=COST_KEY, value=COST_VALUE, advantage=COST_ADVANTAGE,
                       value_target=COST_TARGET, done=AGENT_DONE_KEY, terminated=AGENT_TERMINATED_KEY)
    return estimator
