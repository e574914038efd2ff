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
import torch

from uas_sep_env.stages.gym import StageWrapper
from uas_sep_env.stages.named import record_arguments
from uas_sep_env.stages.registry import make_filter

__all__ = ["CBFActionFilter"]

class CBFActionFilter(StageWrapper):
    """Replace unsafe speed commands by the closest safe one.

    ``CBFActionFilter(env, R_max, *, alpha_s=5.0, gamma=0.2, solver="paper", bounds=GNSSBounds())``:
    against the observation this wrapper last returned (what the policy saw), the worst-case
    state ``s*`` over ``U(o, R_max)`` is computed; action ``a`` (code ``a + 1``) is safe when
    ``h(f(s*, a)) >= (1 - gamma) h(s*)`` for every intruder in view, with the one-second
    prediction of :mod:`uas_sep_env.filters.cbf` (own speed ``clip(v*_i + 2.57 a, 7.5, 36)``,
    intruders at constant velocity). The safe action closest to the nominal one is applied (the
    nominal one whenever safe; ties: larger worst slack, then decelerate); with no safe action,
    the least-violating one (largest worst slack; ties: closest to nominal, then decelerate).
    Observations, rewards and spaces pass through unchanged.

    ``info["cbf"]`` each step (arrays over the ``N`` slots): ``nominal_action``,
    ``filtered_action`` (codes), ``overridden``, ``infeasible`` (bool, ``False`` for aircraft
    not flying), ``min_barrier`` (lowest worst-case barrier in m^2, ``inf`` with no intruder in
    view or not flying) and ``decisions`` (aircraft flying when the action was applied). At the
    episode's end ``info["cbf_episode"]``: ``override_rate`` and ``infeasibility_rate`` --
    fractions of the episode's *active-aircraft decisions* (``nan`` if none) -- with
    ``overrides``, ``infeasible`` and ``decisions`` counts. :attr:`override_rate` /
    :attr:`infeasibility_rate` give the running values.

    Args:
        env: ``UASSep-v0`` or a wrapper of it.
        R_max: Assumed degradation bound in [0, 1].
        alpha_s: Barrier weight in s (> 0).
        gamma: Barrier decay rate in (0, 1).
        solver: ``"paper"`` or ``"exact"``.
        bounds: ``kappa`` (:class:`uas_sep_env.bounds.GNSSBounds`).
    """

    def __init__(self, env: gym.Env, R_max: float | torch.Tensor, **params: Any) -> None:
        record_arguments(self, R_max=R_max, **params)
        super().__init__(env, make_filter("action", R_max, **params))

