"""Wrapper stacks and a quick crossing scenario for the wrapper tests (not a test module)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import gymnasium as gym
import numpy as np
from uas_sep_env.wrappers import CBFActionFilter, GNSSDegradation, ObservationFilter

import uas_sep_env  # noqa: F401  (registers UASSep-v0)
from tests.conftest import QUICK

CROSSING = dataclasses.replace(QUICK, name="crossing", spawn_window_s=60.0, time_limit_s=300)
"""Three routes crossing and merging at the origin: encounters within a few seconds."""


def base_env() -> gym.Env:
    return gym.make("UASSep-v0", scenario=CROSSING)


Builder = Callable[[gym.Env], gym.Env]

STACKS: dict[str, Builder] = {
    "degradation": lambda e: GNSSDegradation(e, R=0.5),
    "degradation_uniform": lambda e: GNSSDegradation(e, R=0.5, model="uniform"),
    "degradation_contamination": lambda e: GNSSDegradation(e, R=0.5, model="contamination"),
    "observation_filter": lambda e: ObservationFilter(e, R_max=0.5),
    "observation_filter_exact": lambda e: ObservationFilter(e, R_max=0.5, solver="exact"),
    "cbf": lambda e: CBFActionFilter(e, R_max=0.5),
    "degradation+observation_filter": lambda e: ObservationFilter(GNSSDegradation(e, R=0.5), 0.5),
    "degradation+cbf": lambda e: CBFActionFilter(GNSSDegradation(e, R=0.5), R_max=0.5),
    "degradation+cbf+observation_filter": lambda e: ObservationFilter(
        CBFActionFilter(GNSSDegradation(e, R=0.5, model="uniform"), R_max=0.5), R_max=0.5),
    "degradation+observation_filter+cbf": lambda e: CBFActionFilter(
        ObservationFilter(GNSSDegradation(e, R=0.3), R_max=0.5, solver="exact"), R_max=0.3),
    "standard_wrappers": lambda e: gym.wrappers.RecordEpisodeStatistics(CBFActionFilter(
        gym.wrappers.TimeLimit(GNSSDegradation(e, R=0.5), 50), R_max=0.5)),
}

OBSERVATION_ONLY = ("degradation", "degradation_uniform", "degradation_contamination",
                    "observation_filter", "observation_filter_exact",
                    "degradation+observation_filter")


def actions(n: int, steps: int, seed: int = 0) -> np.ndarray:
    """A reproducible sequence of nominal action codes, mostly accelerate/hold."""
    rng = np.random.default_rng(seed)
    return rng.choice(3, size=(steps, n), p=[0.2, 0.3, 0.5]).astype(np.int64)
