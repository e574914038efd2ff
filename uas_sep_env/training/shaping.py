"""Training-side pieces: a scenario mixture and an optional off-cruise-speed reward term.

The env's reward (:class:`~uas_sep_env.reward.SeparationReward`) only sees separations and
speed commands, not speeds, so a penalty on flying off cruise speed cannot live there
without a core change. :class:`SpeedDeviationPenalty` adds it as a TorchRL transform during
training only; evaluation always scores with the env's own statistics.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs import Transform

from uas_sep_env.constants import CRUISE_SPEED_MPS
from uas_sep_env.keys import ACTIVE_KEY, OBSERVATION_KEY, REWARD_KEY
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.scenario import Scenario, default_scenario
from uas_sep_env.scenario_generator import RandomScenarios
from uas_sep_env.validation import check_nonnegative, check_unit_interval

__all__ = ["MixedScenarios", "SpeedDeviationPenalty"]


class MixedScenarios:
    """A scenario source: the fixed ``scenario`` with probability ``fixed_fraction``, else a
    random draw from ``random`` (so training sees the evaluation airspace and varied ones).

    Args:
        random: The random source (default :class:`RandomScenarios` with 65 flights).
        scenario: The fixed scenario (default :func:`default_scenario`).
        fixed_fraction: Probability of the fixed scenario per episode, in [0, 1].
    """

    def __init__(
        self,
        random: RandomScenarios | None = None,
        scenario: Scenario | None = None,
        fixed_fraction: float = 0.5,
    ) -> None:
        self.scenario = scenario if scenario is not None else default_scenario()
        self.random = (
            random if random is not None else RandomScenarios(n_flights=self.scenario.n_flights)
        )
        if self.random.n_flights != self.scenario.n_flights:
            raise ValueError(
                f"random source has {self.random.n_flights} flights, the fixed scenario "
                f"{self.scenario.n_flights}; they must agree"
            )
        self.fixed_fraction = check_unit_interval(fixed_fraction, "fixed_fraction")
        self.n_flights = self.scenario.n_flights
        self.max_segments = max(self.random.max_segments, self.scenario.max_waypoints - 1)
        self.max_route_length_m = max(
            self.random.max_route_length_m, self.scenario.max_route_length_m
        )

    def sample(self, generator: torch.Generator) -> Scenario:
        """One scenario, drawn from ``generator``."""
        if float(torch.rand((), generator=generator)) < self.fixed_fraction:
            return self.scenario
        return self.random.sample(generator)


class SpeedDeviationPenalty(Transform):
    """Adds ``-slow_weight * max(0, cruise - v) / cruise - fast_weight * max(0, v - cruise) /
    cruise`` to each still-flying aircraft's reward (per second).

    Without it nothing in the reward ties an aircraft to its schedule: the discounted
    return barely sees an arrival hundreds of seconds away, so a policy may drift slow
    (delay) or fast. The penalty gives every aircraft a "home" speed to return to after a
    manoeuvre. Reads the own speed from ``("next", "agents", "observation")`` through the
    layout (place it before any observation-degrading transform so it sees the true speed)
    and writes ``("next", "agents", "reward")``. Arrived aircraft get no penalty.

    Args:
        layout: The env's observation layout.
        slow_weight: Weight below cruise (>= 0); at the 7.5 m/s floor the penalty is
            ``0.625 * slow_weight`` per second.
        fast_weight: Weight above cruise (>= 0).
    """

    def __init__(
        self, layout: ObservationLayout, slow_weight: float, fast_weight: float = 0.0
    ) -> None:
        super().__init__(in_keys=[], out_keys=[])
        self.layout = layout
        self.slow_weight = check_nonnegative(slow_weight, "slow_weight")
        self.fast_weight = check_nonnegative(fast_weight, "fast_weight")
        self._speed = layout.own_index("speed")

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        obs = next_tensordict.get(OBSERVATION_KEY)
        active = next_tensordict.get(ACTIVE_KEY)
        offset = (obs[..., self._speed].unsqueeze(-1) - CRUISE_SPEED_MPS) / CRUISE_SPEED_MPS
        penalty = self.slow_weight * (-offset).clamp(min=0.0) + self.fast_weight * offset.clamp(
            min=0.0
        )
        reward = next_tensordict.get(REWARD_KEY)
        next_tensordict.set(REWARD_KEY, reward - penalty * active.to(reward.dtype))
        return next_tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return tensordict_reset
