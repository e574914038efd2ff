"""Gymnasium wrappers: GNSS threat models and runtime safety filters for ``UASSep-v0``.

* :class:`GNSSDegradation` -- ``o = (1 - R) s + R xi`` with any registered threat model
  (``model="adversarial"`` -- the paper's danger-hiding adversary --, ``"contamination"``,
  ``"uniform"``, ...); widens the observation space truthfully.
* :class:`ObservationFilter` -- hands the policy the worst-case observation
  ``o* = argmin_{U(o, R_max)} h``.
* :class:`CBFActionFilter` -- filters the action with the discrete-time CBF (Algorithm 1)
  against the observation it last returned; reports in ``info["cbf"]`` and, at the
  episode's end, ``info["cbf_episode"]``.
* :class:`PredictiveActionFilter` -- keeps the policy's command unless it leaves no way to
  stay separated over a 30 s horizon at the worst case; :class:`RightOfWayActionFilter`
  constrains only the give-way aircraft of each pair; reports in ``info["predictive"]`` /
  ``info["predictive_row"]``.
* :class:`SafetyGymnasiumStep` -- the Safety-Gymnasium step ``(obs, reward, cost,
  terminated, truncated, info)``, the cost being the team safety cost ``info["cost"]``
  (outermost; docs/safe_rl.md).
* :class:`StageWrapper` -- any :class:`~uas_sep_env.stages.Stage` (your own too).
* :class:`ScaleObservation` -- observations divided by the layout's scale, in ``[-1, 1]``, for
  policies that want inputs of order one (outermost; :mod:`uas_sep_env.adapters.scaling`).

The vector twins, for ``gym.make_vec("UASSep-v0", ..., vectorization_mode="vector_entry_point")``,
are in :mod:`uas_sep_env.wrappers.vector` under the same names. All are thin adapters over
:mod:`uas_sep_env.stages`. Stack them over the base env, degradation innermost::

    >>> import gymnasium as gym
    >>> import uas_sep_env
    >>> from uas_sep_env.wrappers import CBFActionFilter, GNSSDegradation
    >>> env = CBFActionFilter(GNSSDegradation(gym.make("UASSep-v0"), R=0.5), R_max=0.5)
    >>> obs, info = env.reset(seed=0)
    >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    >>> sorted(info["cbf"])
    ['decisions', 'filtered_action', 'infeasible', 'min_barrier', 'nominal_action', 'overridden']
"""

from uas_sep_env.adapters.scaling import ScaleObservation
from uas_sep_env.stages.gym import StageWrapper

from .cbf_action_filter import CBFActionFilter
from .gnss_degradation import GNSSDegradation
from .observation_filter import ObservationFilter
from .predictive_action_filter import PredictiveActionFilter, RightOfWayActionFilter
from .safety_gymnasium import SafetyGymnasiumStep

__all__ = ["GNSSDegradation", "ObservationFilter", "CBFActionFilter", "PredictiveActionFilter",
           "RightOfWayActionFilter", "StageWrapper", "ScaleObservation", "SafetyGymnasiumStep"]
