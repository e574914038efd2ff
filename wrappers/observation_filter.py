"""``ObservationFilter``: hand the policy the worst-case observation ``o*``.

Example:
    >>> import gymnasium as gym
    >>> import uas_sep_env
    >>> from uas_sep_env.wrappers import GNSSDegradation, ObservationFilter
    >>> env = ObservationFilter(GNSSDegradation(gym.make("UASSep-v0"), R=0.3), R_max=0.5)
    >>> obs, info = env.reset(seed=0)
    >>> env.observation_space.contains(obs)
    True
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from uas_sep_env.filters.params import Parameter
from uas_sep_env.filters.safety_filter import WorstCaseObservationFilter

from ._common import dict_space, inner_layout, rows_and_active, with_rows

__all__ = ["ObservationFilter"]


class ObservationFilter(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Replace positions and speeds by the worst case over ``U(o, R_max)``.

    ``o*`` is ``o`` with, for every intruder in view, the relative position and intruder
    speed of ``s* = argmin_{|s - o|_inf <= R_max kappa} h`` and the own speed against the
    most critical intruder (see :mod:`uas_sep_env.filters.worst_case`). With
    ``solver="paper"`` the closed form ``r* = r~ - 2 R_max kappa_p sign(r~)``,
    ``v*_i = v~_i - R_max kappa_v sign(r*.d_i)``, ``v*_j = v~_j + R_max kappa_v sign(r*.d_j)``;
    ``solver="exact"`` the true minimiser. Headings, distance to goal, previous action and
    validity pass through. The policy acts on ``o*`` unchanged (seed paper, eq. "a = pi(o*)").

    The observation space is widened with ``layout.with_margins(2 R_max kappa_p,
    R_max kappa_v)`` of the inner layout.

    Args:
        env: ``UASSep-v0`` or a wrapper of it (e.g. :class:`GNSSDegradation`).
        R_max: Assumed degradation bound in [0, 1].
        alpha_s: Barrier weight in s (> 0).
        solver: ``"paper"`` or ``"exact"``.
        kappa_pos_m, kappa_speed_mps: Perturbation bounds ``kappa_p`` (m), ``kappa_v`` (m/s).
    """

    def __init__(self, env: gym.Env, R_max: Parameter, alpha_s: float = 5.0,
                 solver: str = "paper", kappa_pos_m: float = 60.0,
                 kappa_speed_mps: float = 2.0) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, R_max=R_max, alpha_s=alpha_s, solver=solver, kappa_pos_m=kappa_pos_m,
            kappa_speed_mps=kappa_speed_mps)
        gym.ObservationWrapper.__init__(self, env)
        layout, n = inner_layout(env)
        self.filter = WorstCaseObservationFilter(R_max, alpha_s, solver, kappa_pos_m,
                                                 kappa_speed_mps, layout=layout)
        self.layout = layout.with_margins(*self.filter.margins())
        self.observation_space = dict_space(env, self.layout, n)

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        rows, active = rows_and_active(observation)
        return with_rows(observation, self.filter.filter(rows, active))
