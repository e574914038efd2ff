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

from uas_sep_env.filters.params import Parameter
from uas_sep_env.filters.safety_filter import GNSSDegrader

from ._common import dict_space, inner_layout, rows_and_active, with_rows

__all__ = ["GNSSDegradation"]


class GNSSDegradation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Degrade every observation: ``o = (1 - R) s + R xi``, ``|xi - s|_inf <= kappa``.

    Models (see :mod:`uas_sep_env.filters.degradation`): ``"deterministic"`` -- the paper's
    adversary (``adversary="hide_danger"``: separations inflated componentwise,
    ``r~ = r + 2 R kappa_p sign(r)``, speeds pushed by ``R kappa_v`` to look diverging; own
    speed and distance to goal against the most critical intruder); ``"probabilistic"`` --
    R-contamination (each aircraft's row fully adversarial with probability ``R``);
    ``"uniform"`` -- benign uniform errors. Headings are exact; inactive rows and empty
    slots stay zero; slots keep their (true-distance) order.

    The wrapper owns its random generator, seeded from ``reset(seed=...)`` through
    :func:`~uas_sep_env.filters.safety_filter.derive_seed`; it never draws from the base
    env's ``np_random``, so runs with and without it see identical traffic. The observation
    space is widened truthfully with ``layout.with_margins(2 R kappa_p, R kappa_v)`` (full
    ``kappa`` for the probabilistic model); ``self.layout`` is that widened layout.

    Args:
        env: ``UASSep-v0`` or a wrapper of it.
        R: Degradation intensity in [0, 1].
        kappa_pos_m: Position bound ``kappa_p`` in m (>= 0).
        kappa_speed_mps: Speed bound ``kappa_v`` in m/s (>= 0).
        model: ``"deterministic"``, ``"probabilistic"`` or ``"uniform"``.
        adversary: ``"hide_danger"`` (default) or ``"show_danger"``.
        alpha_s: Barrier weight (s) with which the adversary ranks intruders.
    """

    def __init__(self, env: gym.Env, R: Parameter, kappa_pos_m: float = 60.0,
                 kappa_speed_mps: float = 2.0, model: str = "deterministic",
                 adversary: str = "hide_danger", alpha_s: float = 5.0) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, R=R, kappa_pos_m=kappa_pos_m, kappa_speed_mps=kappa_speed_mps, model=model,
            adversary=adversary, alpha_s=alpha_s)
        gym.ObservationWrapper.__init__(self, env)
        layout, n = inner_layout(env)
        self.degrader = GNSSDegrader(R, kappa_pos_m, kappa_speed_mps, model, adversary, alpha_s,
                                     layout=layout)
        self.layout = layout.with_margins(*self.degrader.margins())
        self.observation_space = dict_space(env, self.layout, n)

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        if seed is not None or not self.degrader.seeded:
            self.degrader.seed(seed)
        return super().reset(seed=seed, options=options)

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        rows, active = rows_and_active(observation)
        return with_rows(observation, self.degrader.degrade(rows, active))
