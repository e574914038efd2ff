"""Backends agree: in-process, two local worker processes, and Ray on a local instance."""

from __future__ import annotations

from pathlib import Path

import pytest

from uas_sep_env.apps.experiments import SweepDefinition, run_sweep
from uas_sep_env.apps.experiments.store import read_results

from .conftest import record_set


def test_two_local_workers_equal_one(tiny_sweep: SweepDefinition, tiny_results: Path, tmp_path: Path) -> None:
    path = tmp_path / "two.jsonl"
    summary = run_sweep(tiny_sweep, path, workers=2, rows_per_chunk=8, progress=False)
    assert summary.run == tiny_sweep.total_episodes and summary.agent_steps > 0
    assert record_set(read_results(path)[1]) == record_set(read_results(tiny_results)[1])


def test_ray_backend_equals_local(tiny_sweep: SweepDefinition, tiny_results: Path, tmp_path: Path) -> None:
    pytest.importorskip("ray")
    path = tmp_path / "ray.jsonl"
    summary = run_sweep(tiny_sweep, path, backend="ray", workers=2, rows_per_chunk=8, progress=False)
    assert summary.run == tiny_sweep.total_episodes
    assert record_set(read_results(path)[1]) == record_set(read_results(tiny_results)[1])


def test_unknown_backend(tiny_sweep: SweepDefinition, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown backend"):
        run_sweep(tiny_sweep, tmp_path / "x.jsonl", backend="dask")
