"""Kill a sweep subprocess mid-run, restart it with the same command: nothing lost, nothing
duplicated, and the records equal those of an uninterrupted run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from uas_sep_env.apps.experiments import SweepDefinition
from uas_sep_env.apps.experiments.store import read_results

from .conftest import TINY_SWEEP, record_set


def _command(results: Path) -> list[str]:
    return [sys.executable, "-m", "uas_sep_env.apps.cli", "sweep", str(TINY_SWEEP), "--results", str(results),
            "--workers", "1", "--rows-per-chunk", "2", "--quiet"]


def _lines(path: Path) -> int:
    return path.read_bytes().count(b"\n") if path.exists() else 0


def test_kill_and_resume_loses_and_duplicates_nothing(tiny_sweep: SweepDefinition, tiny_results: Path,
                                                      tmp_path: Path) -> None:
    results = tmp_path / "killed.jsonl"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(_command(results), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    try:
        while _lines(results) < 1 + 5:  # header + the first records
            assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
            assert time.monotonic() < deadline, "no records appeared"
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    _, partial = read_results(results)
    assert 5 <= len(partial) < tiny_sweep.total_episodes, "the kill must land mid-run"

    done = subprocess.run(_command(results), env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert f"{len(partial)} already recorded" in done.stdout
    _, records = read_results(results)
    keys = [(r["config"], r["episode"]) for r in records]
    assert len(keys) == len(set(keys)) == tiny_sweep.total_episodes  # no loss, no duplicate
    assert record_set(records) == record_set(read_results(tiny_results)[1])  # same as uninterrupted
    assert all(record_set(records)[k] == v for k, v in record_set(partial).items())  # finished kept
    again = subprocess.run(_command(results), env=env, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and "0 episodes run" in again.stdout
