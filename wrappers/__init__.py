"""Gymnasium wrappers: GNSS degradation and runtime safety filters for ``UASSep-v0``.

* :class:`GNSSDegradation` -- observation wrapper, ``o = (1 - R) s + R xi`` (adversarial,
  R-contamination or uniform); owns its generator, widens the observation space truthfully.
* :class:`ObservationFilter` -- observation wrapper handing the policy the worst-case
  observation ``o* = argmin_{U(o, R_max)} h``.
* :class:`CBFActionFilter` -- ``gym.Wrapper`` that filters the action with the
  discrete-time CBF (Algorithm 1) against the observation it last returned; reports in
  ``info["cbf"]`` and, at the episode's end, ``info["cbf_episode"]``.

Thin adapters over :mod:`uas_sep_env.filters`. Stack them over the base env, degradation
innermost::

    >>> import gymnasium as gym
    >>> import uas_sep_env
    >>> from uas_sep_env.wrappers import CBFActionFilter, GNSSDegradation
    >>> env = CBFActionFilter(GNSSDegradation(gym.make("UASSep-v0"), R=0.5), R_max=0.5)
    >>> obs, info = env.reset(seed=0)
    >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    >>> sorted(info["cbf"])
    ['decisions', 'filtered_action', 'infeasible', 'min_barrier', 'nominal_action', 'overridden']
"""

from .cbf_action_filter import CBFActionFilter
from .gnss_degradation import GNSSDegradation
from .observation_filter import ObservationFilter

__all__ = ["GNSSDegradation", "ObservationFilter", "CBFActionFilter"]
