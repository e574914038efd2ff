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
import torch

from uas_sep_env.stages.gym import StageWrapper
from uas_sep_env.stages.named import record_arguments
from uas_sep_env.stages.registry import make_filter

__all__ = ["ObservationFilter"]

class ObservationFilter(StageWrapper):
    """Replace positions and speeds by the worst case over ``U(o, R_max)``.

    ``ObservationFilter(env, R_max, *, alpha_s=5.0, solver="paper", bounds=GNSSBounds())``:
    ``o*`` is ``o`` with, for every intruder in view, the relative position and intruder speed
    of ``s* = argmin_{|s - o|_inf <= R_max kappa} h`` and the own speed against the most
    critical intruder (see :mod:`uas_sep_env.filters.worst_case`). With ``solver="paper"`` the
    closed form ``r* = r~ - 2 R_max kappa_p sign(r~)``, ``v*_i = v~_i - R_max kappa_v
    sign(r*.d_i)``, ``v*_j = v~_j + R_max kappa_v sign(r*.d_j)``; ``solver="exact"`` the true
    minimiser. Headings, distance to goal, previous action and validity pass through. The
    policy acts on ``o*`` unchanged (seed paper, eq. "a = pi(o*)"). The observation space is
    widened by ``2 R_max kappa_p`` and ``R_max kappa_v``.

    Args:
        env: ``UASSep-v0`` or a wrapper of it (e.g. :class:`GNSSDegradation`).
        R_max: Assumed degradation bound in [0, 1].
        alpha_s: Barrier weight in s (> 0).
        solver: ``"paper"`` or ``"exact"``.
        bounds: ``kappa`` (:class:`uas_sep_env.bounds.GNSSBounds`).
    """

    def __init__(self, env: gym.Env, R_max: float | torch.Tensor, **params: Any) -> None:
        record_arguments(self, R_max=R_max, **params)
        super().__init__(env, make_filter("observation", R_max, **params))

