"""The Gymnasium wrappers' chains in the sensing pass (:mod:`uas_sep_env.stages._gym_chain`):
a stage wrapper on the simulator plans its threat and the safety filters of the stage wrappers
around it into the pass, single env and vector env alike; every observation, reward and report
equals the all-post-hoc stack's, through autoresets and partial resets; the chain is the
call's path and stops at a wrapper that is not a stage wrapper."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

import uas_sep_env  # noqa: F401  (registers UASSep-v0)
from tests.conftest import QUICK
from tests.stages.helpers import all_post_hoc
from uas_sep_env import sensing_kernel
from uas_sep_env.stages import StageWrapper, VectorStageWrapper, make_filter, make_threat

pytestmark = pytest.mark.skipif(not sensing_kernel.AVAILABLE, reason="the sensing pass is the fused kernel")

SHORT = dataclasses.replace(QUICK, time_limit_s=60)
"""Crossing traffic within seconds, episodes of 60 s: sub-envs autoreset in mid-run."""

NUM_ENVS = 4


def _stage(kind: str, vector: bool) -> Any:
    per_row = torch.tensor([0.3, 0.9, 0.5, 0.0]) if vector else 0.7
    stages: dict[str, Callable[[], Any]] = {
        "adversarial": lambda: make_threat("adversarial", R=per_row),
        "contamination": lambda: make_threat("contamination", R=0.6),
        "uniform": lambda: make_threat("uniform", R=0.8),
        "observation": lambda: make_filter("observation", R_max=0.5),
        "cbf": lambda: make_filter("action", R_max=torch.tensor([0.2, 0.6, 1.0, 0.4]) if vector else 0.6, gamma=0.3),
        "exact": lambda: make_filter("observation", R_max=0.4, solver="exact"),
    }
    return stages[kind]()


class PassThrough(gym.vector.VectorWrapper):
    """A vector wrapper that is not a stage wrapper (it changes nothing)."""


def _vector_stack(kinds: tuple[str, ...], foreign_at: int | None = None) -> gym.vector.VectorEnv:
    envs: Any = gym.make_vec("UASSep-v0", num_envs=NUM_ENVS, vectorization_mode="vector_entry_point",
                             scenario=SHORT)
    for k, kind in enumerate(kinds):
        if k == foreign_at:
            envs = PassThrough(envs)
        envs = VectorStageWrapper(envs, _stage(kind, vector=True))
    return envs


def _record(out: list[np.ndarray], info: dict[str, Any]) -> None:
    for key in ("cbf", "cbf_episode", "_cbf_episode"):
        value = info.get(key)
        if isinstance(value, dict):
            out.extend(np.asarray(value[name]).copy() for name in sorted(value))
        elif value is not None:
            out.append(np.asarray(value).copy())


def _vector_run(kinds: tuple[str, ...], steps: int = 130, foreign_at: int | None = None) -> list[np.ndarray]:
    """Random steps through autoresets, and a partial reset (``reset_mask``) in mid-run."""
    envs = _vector_stack(kinds, foreign_at)
    rng = np.random.default_rng(4)
    obs, info = envs.reset(seed=7)
    out = [obs["observation"].copy()]
    for t in range(steps):
        obs, reward, terminated, truncated, info = envs.step(rng.integers(0, 3, (NUM_ENVS, SHORT.n_flights)))
        out += [obs["observation"].copy(), reward.copy(), terminated | truncated]
        _record(out, info)
        if t == 45:
            obs, info = envs.reset(options={"reset_mask": np.array([True, False, False, True])})
            out.append(obs["observation"].copy())
    return out


def _single_run(kinds: tuple[str, ...], episodes: int = 2, checker: bool = True) -> list[np.ndarray]:
    env: Any = gym.make("UASSep-v0", scenario=SHORT, disable_env_checker=not checker)
    for kind in kinds:
        env = StageWrapper(env, _stage(kind, vector=False))
    rng = np.random.default_rng(4)
    out: list[np.ndarray] = []
    for episode in range(episodes):
        obs, info = env.reset(seed=11 + episode)
        out.append(obs["observation"].copy())
        for _ in range(80):
            obs, reward, terminated, truncated, info = env.step(rng.integers(0, 3, SHORT.n_flights))
            out += [obs["observation"].copy(), np.array([reward])]
            _record(out, info)
            if terminated or truncated:
                break
    return out


def _bits(x: np.ndarray) -> np.ndarray:
    x = np.atleast_1d(np.asarray(x))
    return x.view(np.uint8) if x.dtype.kind == "f" else x


def _assert_same(a: list[np.ndarray], b: list[np.ndarray]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(_bits(x), _bits(y))  # bit for bit (signed zeros, NaN payloads)


CHAINS = [("adversarial", "cbf", "observation"), ("adversarial", "observation"), ("cbf",), ("observation", "cbf"),
          ("contamination", "cbf", "observation"), ("uniform", "observation", "cbf")]


@pytest.mark.parametrize("kinds", CHAINS)
def test_vector_chain_in_sensing_equals_post_hoc(monkeypatch: pytest.MonkeyPatch, filter_calls: list[str],
                                                 kinds: tuple[str, ...]) -> None:
    """Every observation, reward, done flag and report (decisions, diagnostics, episode
    rates) through autoresets and a partial reset equals the all-post-hoc stack's, and no
    post-hoc filter kernel runs."""
    fused = _vector_run(kinds)
    assert not filter_calls
    with monkeypatch.context() as m:
        all_post_hoc(m)
        reference = _vector_run(kinds)
    assert filter_calls  # the reference did run them
    _assert_same(fused, reference)


@pytest.mark.parametrize("kinds", CHAINS[:4])
def test_single_chain_in_sensing_equals_post_hoc(monkeypatch: pytest.MonkeyPatch, filter_calls: list[str],
                                                 kinds: tuple[str, ...]) -> None:
    fused = _single_run(kinds, checker=False)
    assert not filter_calls
    # Under gym.make's env checker its one checked reset and step run post hoc (so it checks
    # the simulator's own output: stages/_in_sensing.checks_pending), with the same results.
    _assert_same(_single_run(kinds), fused)
    filter_calls.clear()
    with monkeypatch.context() as m:
        all_post_hoc(m)
        reference = _single_run(kinds)
    assert filter_calls
    _assert_same(fused, reference)


def test_vector_chain_stops_at_a_foreign_wrapper(monkeypatch: pytest.MonkeyPatch, filter_calls: list[str]) -> None:
    """Outside a wrapper that is not a stage wrapper the filters must see its output: they
    run post hoc (the threat inside it still in the pass); the result is the same."""
    fused = _vector_run(("adversarial", "cbf", "observation"), steps=30, foreign_at=1)
    assert filter_calls.count("cbf_slack_pairs") == 30  # post hoc, it assesses as it decides: once a step
    with monkeypatch.context() as m:
        all_post_hoc(m)
        reference = _vector_run(("adversarial", "cbf", "observation"), steps=30, foreign_at=1)
    _assert_same(fused, reference)


def test_vector_chain_stops_at_a_stage_without_a_form(monkeypatch: pytest.MonkeyPatch,
                                                      filter_calls: list[str]) -> None:
    """The exact solver outside degradation + CBF runs post hoc on the pass's rows."""
    fused = _vector_run(("adversarial", "cbf", "exact"), steps=30)
    assert "cbf_slack_pairs" not in filter_calls
    with monkeypatch.context() as m:
        all_post_hoc(m)
        reference = _vector_run(("adversarial", "cbf", "exact"), steps=30)
    _assert_same(fused, reference)


def _reset_after_a_bypass() -> np.ndarray:
    """A sub-env reset on the vector env itself (behind the wrappers: the truth), then a
    partial reset of others through the wrappers: mixed rows when the chain writes them."""
    envs = _vector_stack(("adversarial", "cbf", "observation"))
    envs.reset(seed=3)
    hold = np.ones((NUM_ENVS, SHORT.n_flights), dtype=np.int64)
    for _ in range(20):
        envs.step(hold)
    envs.unwrapped.reset(options={"reset_mask": np.array([False, True, False, False])})
    obs, _ = envs.reset(options={"reset_mask": np.array([False, False, True, True])})
    return obs["observation"].copy()


def test_vector_rows_without_the_plan_run_post_hoc(monkeypatch: pytest.MonkeyPatch) -> None:
    """Rows sensed without the plan: the chain's first wrapper hands the truth's rows back
    and every stage runs post hoc; the observation equals the all-post-hoc stack's."""
    fused = _reset_after_a_bypass()
    with monkeypatch.context() as m:
        all_post_hoc(m)
        reference = _reset_after_a_bypass()
    _assert_same([fused], [reference])


def _branch_run(second_outer: bool) -> list[np.ndarray]:
    """Degradation wrapped by an observation filter, stepped through it; with
    ``second_outer``, the same degradation wrapper is also wrapped by another observation
    filter (never called)."""
    inner = _vector_stack(("adversarial",))
    envs = VectorStageWrapper(inner, make_filter("observation", R_max=0.5))
    if second_outer:
        VectorStageWrapper(inner, make_filter("observation", R_max=1.0))
    obs, _ = envs.reset(seed=2)
    out = [obs["observation"].copy()]
    hold = np.ones((NUM_ENVS, SHORT.n_flights), dtype=np.int64)
    for _ in range(25):
        obs, *_ = envs.step(hold)
        out.append(obs["observation"].copy())
    return out


def test_chain_is_the_call_path(monkeypatch: pytest.MonkeyPatch, filter_calls: list[str]) -> None:
    """A stage wrapper wrapped by two others joins only the chain of the one calling it, and
    knows no caller between calls."""
    fused = _branch_run(second_outer=True)
    assert not filter_calls
    with monkeypatch.context() as m:
        all_post_hoc(m)
        reference = _branch_run(second_outer=False)
    _assert_same(fused, reference)
    inner = _vector_stack(("adversarial",))
    outer = VectorStageWrapper(inner, make_filter("observation", R_max=0.5))
    outer.reset(seed=0)
    assert inner._outside() is None
