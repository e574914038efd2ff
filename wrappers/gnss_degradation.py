"""``GNSSDegradation``: hand the policy GNSS-degraded observations.

Example:
    >>> import gymnasium as gym
    >>> import uas_sep_env
    >>> from uas_sep_env.wrappers import GNSSDegradation
    >>> env = GNSSDegradation(gym.make("UASSep-v0"), R=0.5)
    >>> obs, info = env.reset(seed=0)
    >>> env.observation_space.contains(obs)
    True
    >>> env.layout.position_margin_m, env.layout.speed_margin_mps  # 2 R kappa_p, R kappa_v
    (60.0, 1.0)
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import torch

from uas_sep_env.stages.gym import StageWrapper
from uas_sep_env.stages.named import record_arguments
from uas_sep_env.stages.registry import make_threat

__all__ = ["GNSSDegradation"]

class GNSSDegradation(StageWrapper):
    """Degrade every observation: ``o = (1 - R) s + R xi``, ``|xi - s|_inf <= kappa``.

    ``GNSSDegradation(env, R, *, model="adversarial", **params)``: ``model`` names a registered
    threat model (:func:`uas_sep_env.stages.stage_names("threat") <uas_sep_env.stages.stage_names>`),
    ``params`` are its keyword arguments. Built in: ``"adversarial"`` -- the paper's adversary
    (``adversary="hide_danger"``: separations inflated componentwise, ``r~ = r + 2 R kappa_p
    sign(r)``, speeds pushed by ``R kappa_v`` to look diverging; own speed and distance to goal
    against the most critical intruder; parameters ``bounds``, ``adversary``, ``alpha_s``);
    ``"contamination"`` -- R-contamination (each aircraft's row fully adversarial with
    probability ``R``); ``"uniform"`` -- benign uniform errors. The old names
    ``"deterministic"`` / ``"probabilistic"`` still work (``DeprecationWarning``).

    Random draws derive from the env's per-episode keys (never from the base env's
    ``np_random``), so traffic is identical with and without the wrapper and ``reset(seed=s)``
    fixes every draw. The observation space is widened truthfully; ``self.layout`` is the
    widened layout.

    Args:
        env: ``UASSep-v0`` or a wrapper of it.
        R: Degradation intensity in [0, 1].
        model: Threat-model name.
        **params: The model's keyword arguments (e.g. ``bounds=GNSSBounds(...)``).
    """

    def __init__(self, env: gym.Env, R: float | torch.Tensor, *, model: str = "adversarial", **params: Any) -> None:
        record_arguments(self, R=R, model=model, **params)
        super().__init__(env, make_threat(model, R, **params))

