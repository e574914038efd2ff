"""Training-side scenario mixture: the evaluation airspace and random ones, per episode."""

from __future__ import annotations

import torch

from uas_sep_env.scenario import Scenario, default_scenario
from uas_sep_env.scenario_generator import RandomScenarios
from uas_sep_env.validation import check_unit_interval

__all__ = ["MixedScenarios"]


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
