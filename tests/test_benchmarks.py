"""The benchmark scripts run (tiny sizes) and print their tables; nothing is timed here."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.mark.parametrize(("script", "args", "expected"), [
    ("step_profile.py", ["--batches", "2", "--warmup", "30", "--repeats", "2"],
     ["sensing (", "whole step", "UASSep-v0 (gymnasium.make)"]),
    ("step_profile.py", ["--batches", "2", "--warmup", "30", "--repeats", "2", "--kernel", "torch"],
     ["sensing (torch", "whole step"]),
    ("env_throughput.py", ["--batches", "2", "--steps", "20", "--threads", "1"],
     ["UASSep-v0 (gymnasium.make)", "BatchedAirspace (core)"]),
    ("stack_step_cost.py", ["--batch", "2", "--warmup", "20", "--rounds", "2", "--steps", "1"],
     ["bare env", "paired +ms", "degradation + CBF + observation filter", "gauss_markov"]),
    ("predictive_cost.py", ["--batch", "4", "--warmup", "30", "--rounds", "2", "--steps", "1", "--calls", "1"],
     ["degradation + predictive", "degradation + certified", "predictive: plan kernel", "certified: whole decision"]),
    ("threat_overhead.py", ["--batch", "2", "--warmup", "20", "--rounds", "2", "--steps", "1", "--post-hoc",
                            "--models", "gauss_markov,dropout"],
     ["bare env", "paired %", "gauss_markov [post hoc]", "dropout"]),
    ("gpu_check.py", ["--dry-run"],
     ["DRY RUN", "PASS  active masks equal: True", "sweep slice", "training", "all checks passed"]),
    ("train_profile.py", ["--configs", "recipe:fast15", "--warmup", "1", "--iterations", "1", "--rounds", "1"],
     ["recipe:fast15", "epochs cpu s", "total wall s"]),
    ("sweep_profile.py", ["--rows", "1", "--filters", "none", "action"],
     ["policy", "simulator step", "stage transforms", "action"]),
])
def test_benchmark_script_runs(script: str, args: list[str], expected: list[str]) -> None:
    done = subprocess.run([sys.executable, str(BENCHMARKS / script), *args], capture_output=True, text=True,
                          timeout=300, check=False)
    assert done.returncode == 0, done.stderr
    for text in expected:
        assert text in done.stdout
