"""``PredictiveActionFilter`` and ``RightOfWayActionFilter``: the predictive action filter
(closest approach over a horizon at the worst-case state) and its right-of-way variant.

Example:
    >>> import gymnasium as gym
    >>> import uas_sep_env
    >>> from uas_sep_env.wrappers import GNSSDegradation, PredictiveActionFilter
    >>> env = PredictiveActionFilter(GNSSDegradation(gym.make("UASSep-v0"), R=0.5), R_max=0.7)
    >>> obs, info = env.reset(seed=0)
    >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    >>> sorted(info["predictive"])
    ['best_slack_m', 'decisions', 'filtered_action', 'infeasible', 'nominal_action', 'overridden']
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import torch

from uas_sep_env.stages.gym import StageWrapper
from uas_sep_env.stages.named import record_arguments
from uas_sep_env.stages.registry import make_filter

__all__ = ["PredictiveActionFilter", "RightOfWayActionFilter"]

class PredictiveActionFilter(StageWrapper):
    """Keep the policy's speed command unless it leaves no way to stay separated.

    ``PredictiveActionFilter(env, R_max, *, horizon_s=30, separation_m=200.0, backup="best",
    fallback="least_violating", alpha_s=5.0, solver="paper", bounds=GNSSBounds())``: against the
    observation this wrapper last returned (what the policy saw), at the worst-case state over
    ``U(o, R_max)``, each code is flown for one second and then the best backup code is held
    for the rest of ``horizon_s`` (the environment's speed law; intruders at constant velocity);
    a code is certified when the predicted closest approach to every intruder in view is at
    least ``separation_m``. The policy's code is kept when certified, else the closest
    certified one is applied; with none certified, ``fallback`` decides (``"least_violating"``:
    the largest closest approach; ``"nominal"``: the policy's code). See
    :class:`uas_sep_env.stages.PredictiveSafetyFilter` and docs/filters.md.

    ``info["predictive"]`` each step (arrays over the ``N`` slots): ``nominal_action``,
    ``filtered_action``, ``overridden``, ``infeasible`` (no code certified), ``best_slack_m``
    (largest predicted closest approach minus ``separation_m``, m) and ``decisions``; at the
    episode's end ``info["predictive_episode"]`` with the override and infeasibility rates.
    """

    def __init__(self, env: gym.Env, R_max: float | torch.Tensor, **params: Any) -> None:
        record_arguments(self, R_max=R_max, **params)
        super().__init__(env, make_filter("predictive", R_max, **params))


class RightOfWayActionFilter(StageWrapper):
    """:class:`PredictiveActionFilter` in which a pair constrains only its give-way aircraft (rules of
    the air: the overtaking aircraft gives way, both give way head-on, otherwise the aircraft that
    has the other on its right). Same arguments; reports under ``info["predictive_row"]``.
    """

    def __init__(self, env: gym.Env, R_max: float | torch.Tensor, **params: Any) -> None:
        record_arguments(self, R_max=R_max, **params)
        super().__init__(env, make_filter("predictive_row", R_max, **params))

