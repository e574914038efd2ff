"""Helpers shared by the stage tests."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from torchrl.envs import Transform

from tests.conftest import QUICK
from uas_sep_env.keys import OBSERVATION_KEY
from uas_sep_env.stages import make_filter, make_threat
from uas_sep_env.stages import plan as stage_plan

__all__ = ["ShiftIntruders", "random_traffic", "all_post_hoc", "SHORT", "NUM_ENVS", "stage_of", "PassThrough",
           "VectorPassThrough", "assert_same"]

SHORT = dataclasses.replace(QUICK, time_limit_s=60)
"""Crossing traffic within seconds, episodes of 60 s: rows reset in mid-run."""

NUM_ENVS = 4


def stage_of(kind: str, vector: bool) -> Any:
    """A fresh stage of ``kind`` (per-row parameters on the vector env)."""
    per_row = torch.tensor([0.3, 0.9, 0.5, 0.0]) if vector else 0.7
    stages: dict[str, Callable[[], Any]] = {
        "adversarial": lambda: make_threat("adversarial", R=per_row),
        "contamination": lambda: make_threat("contamination", R=0.6),
        "uniform": lambda: make_threat("uniform", R=0.8),
        "gauss_markov": lambda: make_threat("gauss_markov", R=0.6, sigma_speed_mps=1.0),
        "dropout": lambda: make_threat("dropout", R=0.5),
        "observation": lambda: make_filter("observation", R_max=0.5),
        "weighted": lambda: make_filter("observation", R_max=0.5, aircraft_bounds="accuracy"),
        "cbf": lambda: make_filter("action", R_max=torch.tensor([0.2, 0.6, 1.0, 0.4]) if vector else 0.6, gamma=0.3),
        "exact": lambda: make_filter("observation", R_max=0.4, solver="exact"),
        "predictive": lambda: make_filter("predictive", R_max=0.5),
        "certified": lambda: make_filter("certified", R_max=torch.tensor([0.4, 1.0, 0.0, 0.7]) if vector else 0.8,
                                         horizon_s=20),
        "certified_one_change": lambda: make_filter("certified", R_max=0.5, intruder_model="one_change",
                                                    fallback="least_violating", separation_m=150.0),
    }
    return stages[kind]()


class PassThrough(gym.ObservationWrapper):
    """A user's wrapper that changes nothing (the stage wrappers outside it run post hoc)."""

    def observation(self, observation: Any) -> Any:
        return observation


class VectorPassThrough(gym.vector.VectorWrapper):
    """A vector wrapper that is not a stage wrapper (it changes nothing)."""


def _bits(x: np.ndarray) -> np.ndarray:
    x = np.atleast_1d(np.asarray(x))
    return x.view(np.uint8) if x.dtype.kind == "f" else x


def assert_same(a: list[np.ndarray], b: list[np.ndarray]) -> None:
    """Equal lists of arrays, bit for bit (signed zeros, NaN payloads)."""
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(_bits(x), _bits(y))


def random_traffic(dtype: torch.dtype, seed: int, slowest_mps: float = 7.5
                   ) -> tuple[torch.Tensor, torch.Tensor, tuple[torch.Tensor, ...]]:
    """``(position (5, 24, 2), active (5, 24), own block)`` of random traffic for the sensing
    kernel: row 1 has aircraft sharing an east coordinate, row 2 a north one (signs of zero
    matter), row 3 none flying."""
    g = torch.Generator().manual_seed(seed)
    b, n = 5, 24
    position = (torch.rand(b, n, 2, generator=g, dtype=torch.float64) * 4000.0).round().to(dtype)
    position[1, :6, 0] = position[1, 0, 0]
    position[2, :6, 1] = position[2, 0, 1]
    active = torch.rand(b, n, generator=g) < 0.8
    active[3] = False
    own = tuple(x.to(dtype) for x in (torch.rand(b, n, generator=g) * 30.0 + slowest_mps,
                                      (torch.rand(b, n, generator=g) * 2.0 - 1.0) * torch.pi,
                                      torch.rand(b, n, generator=g) * 9000.0,
                                      torch.randint(-1, 2, (b, n), generator=g) * 2.57))
    return position, active, own


class ShiftIntruders(Transform):
    """A foreign transform that moves every valid intruder 7 m east (so a stage behind it
    must see its rows, never the simulator's)."""

    def __init__(self) -> None:
        super().__init__(in_keys=[OBSERVATION_KEY], out_keys=[OBSERVATION_KEY])

    def _call(self, next_tensordict):  # type: ignore[no-untyped-def]
        rows = next_tensordict.get(OBSERVATION_KEY).clone()
        rows[..., 4::5] += 7.0 * rows[..., 8::5]
        next_tensordict.set(OBSERVATION_KEY, rows)
        return next_tensordict

    def _reset(self, tensordict, tensordict_reset):  # type: ignore[no-untyped-def]
        return self._call(tensordict_reset)


def all_post_hoc(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every stage of a plan after the sensing pass: no stage offers a sensing form."""
    monkeypatch.setattr(stage_plan, "threat_of", lambda stage, airspace: None)
    monkeypatch.setattr(stage_plan, "filter_of", lambda stage, airspace: None)
