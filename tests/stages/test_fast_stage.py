"""A new per-aircraft threat model written in one file (``examples/fast_stage.py``) runs in the
simulator's sensing pass when given to the simulator, with results equal bit for bit to the
same class run after the step (behind a foreign pass-through wrapper), through resets, partial
resets and autoresets."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tests.stages.helpers import NUM_ENVS, SHORT, VectorPassThrough
from tests.stages.test_aircraft_in_pass import _assert_bits
from uas_sep_env.adapters.envs.vector_env import UASSepVectorEnv
from uas_sep_env.stages import VectorStageWrapper, make_threat, stage_names


def _example() -> Any:
    if "fast_stage_example" not in sys.modules:
        path = Path(__file__).resolve().parents[2] / "examples" / "fast_stage.py"
        spec = importlib.util.spec_from_file_location("fast_stage_example", path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules["fast_stage_example"] = module
        spec.loader.exec_module(module)
    return sys.modules["fast_stage_example"]


def _run(given: bool, R: Any) -> tuple[Any, list[np.ndarray]]:
    stage = make_threat("random_walk", R=R, sigma_m=4.0)
    envs: Any = (UASSepVectorEnv(NUM_ENVS, scenario=SHORT, stages=[stage]) if given
                 else VectorStageWrapper(VectorPassThrough(UASSepVectorEnv(NUM_ENVS, scenario=SHORT)), stage))
    rng = np.random.default_rng(1)
    obs, _ = envs.reset(seed=3)
    out = [obs["observation"].copy()]
    for t in range(110):
        obs, reward, terminated, truncated, _ = envs.step(rng.integers(0, 3, (NUM_ENVS, SHORT.n_flights)))
        out += [obs["observation"].copy(), reward.copy()]
        if t == 40:
            obs, _ = envs.reset(options={"reset_mask": np.array([False, True, True, False])})
            out.append(obs["observation"].copy())
    return envs, out


def test_a_stage_in_one_file_runs_in_the_pass_and_equals_its_torch_reference() -> None:
    example = _example()
    assert "random_walk" in stage_names("threat")
    R = torch.tensor([0.2, 1.0, 0.5, 0.7])
    envs, given = _run(True, R)
    assert isinstance(envs.airspace.stages.stages[0], example.RandomWalk)
    assert envs.airspace.stages.in_pass == (1 if envs.airspace.kernel == "fused" else 0)
    _, reference = _run(False, R)
    _assert_bits(given, reference)
    _, bare = _run(True, 0.0)
    assert not all(np.array_equal(a, b) for a, b in zip(given, bare, strict=True))
