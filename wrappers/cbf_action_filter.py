"""``CBFActionFilter``: the discrete-time CBF action filter (seed paper, Algorithm 1).

Example:
    >>> import gymnasium as gym
    >>> import uas_sep_env
    >>> from uas_sep_env.wrappers import CBFActionFilter
    >>> env = CBFActionFilter(gym.make("UASSep-v0"), R_max=0.5)
    >>> obs, info = env.reset(seed=0)
    >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    >>> int(info["cbf"]["decisions"])  # one aircraft flying at t = 0
    1
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch

from uas_sep_env.filters.params import Parameter
from uas_sep_env.filters.safety_filter import CBFSafetyFilter
from uas_sep_env.validation import check_action_codes

from ._common import inner_layout, rows_and_active

__all__ = ["CBFActionFilter"]


class CBFActionFilter(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Replace unsafe speed commands by the closest safe one.

    Against the observation this wrapper last returned (what the policy saw), the worst-case
    state ``s*`` over ``U(o, R_max)`` is computed; action ``a`` (code ``a + 1``) is safe when
    ``h(f(s*, a)) >= (1 - gamma) h(s*)`` for every intruder in view, with the one-second
    prediction of :mod:`uas_sep_env.filters.cbf` (own speed ``clip(v*_i + 2.57 a, 7.5, 36)``,
    intruders at constant velocity). The safe action closest to the nominal one is applied
    (the nominal one whenever safe; ties: larger worst slack, then decelerate); with no
    safe action, the least-violating one (largest worst slack; ties: closest to nominal,
    then decelerate). Observations, rewards and spaces pass through unchanged.

    ``info["cbf"]`` each step (arrays over the ``N`` slots): ``nominal_action``,
    ``filtered_action`` (codes), ``overridden``, ``infeasible`` (bool, ``False`` for
    aircraft not flying), ``min_barrier`` (lowest worst-case barrier in m^2, ``inf`` with no
    intruder in view or not flying) and ``decisions`` (aircraft flying when the action was
    applied). At the episode's end ``info["cbf_episode"]``: ``override_rate`` and
    ``infeasibility_rate`` -- fractions of the episode's *active-aircraft decisions* (sum of
    ``decisions``; ``nan`` if none) -- with ``overrides``, ``infeasible`` and ``decisions``
    counts. :attr:`override_rate` / :attr:`infeasibility_rate` give the running values.

    Args:
        env: ``UASSep-v0`` or a wrapper of it.
        R_max: Assumed degradation bound in [0, 1].
        alpha_s: Barrier weight in s (> 0).
        gamma: Barrier decay rate in (0, 1).
        solver: ``"paper"`` or ``"exact"``.
        kappa_pos_m, kappa_speed_mps: Perturbation bounds ``kappa_p`` (m), ``kappa_v`` (m/s).
    """

    def __init__(self, env: gym.Env, R_max: Parameter, alpha_s: float = 5.0, gamma: float = 0.2,
                 solver: str = "paper", kappa_pos_m: float = 60.0,
                 kappa_speed_mps: float = 2.0) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, R_max=R_max, alpha_s=alpha_s, gamma=gamma, solver=solver,
            kappa_pos_m=kappa_pos_m, kappa_speed_mps=kappa_speed_mps)
        gym.Wrapper.__init__(self, env)
        layout, self._n = inner_layout(env)
        self.filter = CBFSafetyFilter(R_max, alpha_s, gamma, solver, kappa_pos_m,
                                      kappa_speed_mps, layout=layout)
        self._last_observation: dict[str, Any] | None = None
        self._counts = np.zeros(3, dtype=np.int64)  # decisions, overrides, infeasible

    @property
    def override_rate(self) -> float:
        """Overridden fraction of this episode's active-aircraft decisions so far."""
        return float(self._counts[1] / self._counts[0]) if self._counts[0] else float("nan")

    @property
    def infeasibility_rate(self) -> float:
        """Infeasible fraction of this episode's active-aircraft decisions so far."""
        return float(self._counts[2] / self._counts[0]) if self._counts[0] else float("nan")

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        observation, info = self.env.reset(seed=seed, options=options)
        self._last_observation = observation
        self._counts[:] = 0
        return observation, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if self._last_observation is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        codes = np.asarray(check_action_codes(action, (self._n,)), dtype=np.int64)
        rows, active = rows_and_active(self._last_observation)
        decision = self.filter.decide(rows, torch.from_numpy(codes), active)
        filtered = decision.action.numpy()
        observation, reward, terminated, truncated, info = self.env.step(filtered)
        self._last_observation = observation
        report = {
            "nominal_action": codes,
            "filtered_action": filtered,
            "overridden": decision.overridden.numpy(),
            "infeasible": decision.infeasible.numpy(),
            "min_barrier": decision.min_barrier.numpy(),
            "decisions": int(decision.active.sum()),
        }
        self._counts += (report["decisions"], int(report["overridden"].sum()),
                         int(report["infeasible"].sum()))
        info = dict(info)
        info["cbf"] = report
        if terminated or truncated:
            info["cbf_episode"] = {
                "override_rate": self.override_rate,
                "infeasibility_rate": self.infeasibility_rate,
                "decisions": int(self._counts[0]),
                "overrides": int(self._counts[1]),
                "infeasible": int(self._counts[2]),
            }
        return observation, reward, terminated, truncated, info
