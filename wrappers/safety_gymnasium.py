"""``SafetyGymnasiumStep``: the Safety-Gymnasium step convention, a cost beside the reward.

Safety-Gymnasium (and OmniSafe, built on it) step an env as ``obs, reward, cost, terminated,
truncated, info = env.step(action)``. This wrapper returns that six-tuple, the cost being
the env's team safety cost ``info["cost"]`` (:mod:`uas_sep_env.cost`: by default the number
of NMACs that began this step, so an episode's summed cost is its NMAC count); ``reset`` is
unchanged (``obs, info``) and ``info`` keeps every entry (``agent_costs`` too). It is the
outermost wrapper: wrap the stack you want (degradation, filters) and then this, as
Safety-Gymnasium's own ``Gymnasium2SafetyGymnasium`` converter does.

Example:
    >>> import gymnasium as gym
    >>> import uas_sep_env
    >>> from uas_sep_env.wrappers import GNSSDegradation, ObservationFilter, SafetyGymnasiumStep
    >>> env = SafetyGymnasiumStep(ObservationFilter(GNSSDegradation(gym.make("UASSep-v0"), R=0.5), R_max=0.7))
    >>> obs, info = env.reset(seed=0)
    >>> obs, reward, cost, terminated, truncated, info = env.step(env.action_space.sample())
    >>> cost == info["cost"], type(cost)
    (True, <class 'float'>)

The vector twin :class:`uas_sep_env.wrappers.vector.SafetyGymnasiumStep` returns ``costs``
``(num_envs,)`` float64 beside the rewards.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

__all__ = ["SafetyGymnasiumStep", "VectorSafetyGymnasiumStep"]


def _check_cost_key(cost_key: Any) -> str:
    if not isinstance(cost_key, str) or not cost_key:
        raise TypeError(f"cost_key must be a non-empty string (an info key), got {cost_key!r}")
    return cost_key


class SafetyGymnasiumStep(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """``step`` returns ``(obs, reward, cost, terminated, truncated, info)``.

    Args:
        env: ``UASSep-v0`` or any wrapper stack over it (anything whose ``info`` holds the
            cost).
        cost_key: The ``info`` entry that is the step's cost (default ``"cost"``, the team
            cost; a custom :class:`~uas_sep_env.cost.CostFunction` given to ``UASSep-v0`` as
            ``cost_fn`` changes what it holds).

    Raises:
        KeyError: a step's ``info`` lacks ``cost_key`` (the message names the keys it has).
    """

    def __init__(self, env: gym.Env, cost_key: str = "cost") -> None:
        gym.utils.RecordConstructorArgs.__init__(self, cost_key=cost_key)
        gym.Wrapper.__init__(self, env)
        self.cost_key = _check_cost_key(cost_key)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, float, bool, bool, dict[str, Any]]:  # type: ignore[override]
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self.cost_key not in info:
            raise KeyError(f"info has no {self.cost_key!r} entry (it has {sorted(info)})")
        return obs, reward, float(info[self.cost_key]), terminated, truncated, info


class VectorSafetyGymnasiumStep(gym.vector.VectorWrapper):
    """Vector twin: ``step`` returns ``(obs, rewards, costs, terminations, truncations,
    infos)`` with ``costs`` the ``(num_envs,)`` float64 ``infos[cost_key]``.

    Args:
        env: ``gym.make_vec("UASSep-v0", ..., vectorization_mode="vector_entry_point")`` or a
            vector wrapper stack over it.
        cost_key: As for :class:`SafetyGymnasiumStep`.
    """

    def __init__(self, env: gym.vector.VectorEnv, cost_key: str = "cost") -> None:
        super().__init__(env)
        self.cost_key = _check_cost_key(cost_key)

    def step(self, actions: Any) -> tuple[Any, Any, np.ndarray, Any, Any, dict[str, Any]]:  # type: ignore[override]
        obs, rewards, terminations, truncations, infos = self.env.step(actions)
        if self.cost_key not in infos:
            raise KeyError(f"infos has no {self.cost_key!r} entry (it has {sorted(infos)})")
        costs = np.asarray(infos[self.cost_key], dtype=np.float64).reshape(self.num_envs)
        return obs, rewards, costs, terminations, truncations, infos
