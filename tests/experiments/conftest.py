"""Fixtures for the experiment tests: the tiny sweep (tiny scenario, rule-based policy)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from uas_sep_env.apps.experiments import SweepDefinition, load_sweep, run_sweep
from uas_sep_env.apps.experiments.store import read_results

HERE = Path(__file__).parent
TINY_SWEEP = HERE / "tiny_sweep.toml"


def record_set(records: list[dict]) -> dict[tuple[str, int], dict]:
    """Records keyed by (config, episode), without the per-line checksum."""
    return {(r["config"], r["episode"]): {k: v for k, v in r.items() if k != "check"} for r in records}


@pytest.fixture(scope="session")
def tiny_sweep() -> SweepDefinition:
    """10 configurations x 3 episodes on a 12-flight scenario (about 220 steps an episode)."""
    return load_sweep(TINY_SWEEP)


@pytest.fixture(scope="session")
def tiny_results(tiny_sweep: SweepDefinition, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny sweep run once, in this process (rows_per_chunk=8)."""
    path = tmp_path_factory.mktemp("sweep") / "tiny.jsonl"
    threads = torch.get_num_threads()
    run_sweep(tiny_sweep, path, workers=1, rows_per_chunk=8, progress=False)
    assert torch.get_num_threads() == threads
    assert len(read_results(path)[1]) == tiny_sweep.total_episodes
    return path
