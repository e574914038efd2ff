"""Traffic density as a scenario parameter: the same routes and spawn window, more or fewer
flights."""

from __future__ import annotations

import dataclasses
import math

from uas_sep_env.scenario import Scenario
from uas_sep_env.validation import check_int

__all__ = ["with_flights"]


def with_flights(scenario: Scenario, flights: int) -> Scenario:
    """``scenario`` with ``flights`` flights an episode over the same spawn window, shared
    among the routes in proportion to their original counts (largest remainders; at least one
    per route). The scenario's own validation then checks that every route's flights fit the
    window at the minimum in-trail spacing.

    Raises:
        ValueError: fewer flights than routes, or more than the window admits.
    """
    flights = check_int(flights, "flights", len(scenario.routes))
    total = scenario.n_flights
    shares = [route.flights * flights / total for route in scenario.routes]
    counts = [max(1, math.floor(s)) for s in shares]
    order = sorted(range(len(shares)), key=lambda i: shares[i] - math.floor(shares[i]), reverse=True)
    k = 0
    while sum(counts) < flights:
        counts[order[k % len(order)]] += 1
        k += 1
    while sum(counts) > flights:  # only when the at-least-one rule pushed it over
        i = max(range(len(counts)), key=lambda j: counts[j])
        counts[i] -= 1
    routes = tuple(dataclasses.replace(route, flights=c) for route, c in zip(scenario.routes, counts, strict=True))
    return dataclasses.replace(scenario, name=f"{scenario.name}@{flights}", routes=routes)
