"""The ``uas-sep`` command line: bad input is one clear line on stderr and exit status 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest


@pytest.mark.parametrize(
    ("argv", "command", "fragment"),
    [
        ([], "", "the following arguments are required: command"),
        (["demo", "--episodes", "0"], "demo", "argument --episodes: must be >= 1, got 0"),
        (["demo", "--seed", "-1"], "demo", "argument --seed: must be an int in [0, 4294967295], got -1"),
        (["demo", "--seed", "4294967295", "--episodes", "2"], "demo", "seed + episodes - 1"),
        (["demo", "--seed", "x"], "demo", "argument --seed: must be an int"),
        (["evaluate", "--threads", "0"], "evaluate", "argument --threads: must be >= 1, got 0"),
        (["evaluate", "--episodes", "-5"], "evaluate", "argument --episodes: must be >= 1, got -5"),
        (["evaluate", "--num-envs", "0"], "evaluate", "argument --num-envs: must be >= 1, got 0"),
        (["evaluate", "--seed", "-1"], "evaluate", "argument --seed: must be an int in [0, "),
        (["evaluate", "--degradation-r", "1.5"], "evaluate", "argument --degradation-r: must be in [0, 1], got 1.5"),
        (["evaluate", "--degradation-r", "nan"], "evaluate", "argument --degradation-r: must be in [0, 1], got nan"),
        (["train", "--seed", "-3"], "train", "argument --seed: must be an int in [0, "),
        (["train", "--num-envs", "0"], "train", "argument --num-envs: must be >= 1, got 0"),
        (["train", "--num-threads", "0"], "train", "argument --num-threads: must be >= 1, got 0"),
        (["train", "--max-wall-time-s", "inf"], "train", "argument --max-wall-time-s: must be in (0, "),
        (["train", "--final-eval-episodes", "-1"], "train", "argument --final-eval-episodes: must be >= 0, got -1"),
        (["train", "--nmac-entry-penalty", "-1"], "train", "argument --nmac-entry-penalty: must be in [0, "),
        (["sweep", "quick", "--threads", "0"], "sweep", "argument --threads: must be >= 1, got 0"),
        (["sweep", "quick", "--workers", "0"], "sweep", "argument --workers: must be >= 1, got 0"),
        (["sweep", "quick", "--rows-per-chunk", "0"], "sweep", "argument --rows-per-chunk: must be >= 1, got 0"),
        (["sweep", "quick", "--max-chunks", "-1"], "sweep", "argument --max-chunks: must be >= 0, got -1"),
        (["sweep", "quick", "--episodes", "0"], "sweep", "argument --episodes: must be >= 1, got 0"),
        (["sweep", "quick", "--bogus"], "sweep", "unrecognized arguments: --bogus"),
        (["report"], "report", "the following arguments are required: results"),
    ],
)
def test_bad_flags_are_one_line_and_status_2(cli_error, argv, command, fragment) -> None:  # type: ignore[no-untyped-def]
    line = cli_error(argv, command.strip() or "")
    assert fragment in line


def test_train_config_file_errors_are_one_line(cli_error, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    listed = tmp_path / "cfg.json"
    listed.write_text("[1, 2]")
    assert "must hold one table/object" in cli_error(["train", "--config", str(listed)], "train")
    broken = tmp_path / "broken.json"
    broken.write_text("{")
    assert "not valid JSON" in cli_error(["train", "--config", str(broken)], "train")
    unknown = tmp_path / "unknown.json"
    unknown.write_text(json.dumps({"sede": 1}))
    assert "unknown TrainConfig keys ['sede']" in cli_error(["train", "--config", str(unknown)], "train")
    assert "not found" in cli_error(["train", "--config", str(tmp_path / "missing.json")], "train")
    utf16 = tmp_path / "utf16.json"
    utf16.write_text(json.dumps({"seed": 1}), encoding="utf-16")
    assert "it is UTF-16" in cli_error(["train", "--config", str(utf16)], "train")
    assert "is a directory" in cli_error(["train", "--config", str(tmp_path)], "train")


def test_evaluate_input_files_are_one_line(cli_error, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    assert "checkpoint not found" in cli_error(["evaluate", "--checkpoint", str(tmp_path / "no.pt")], "evaluate")
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint")
    assert "was rejected" in cli_error(["evaluate", "--checkpoint", str(garbage)], "evaluate")
    utf16 = tmp_path / "s.toml"
    utf16.write_text('name = "x"', encoding="utf-16")
    assert "UTF-16" in cli_error(["evaluate", "--policy", "hold", "--scenario", str(utf16)], "evaluate")
    assert "is a directory" in cli_error(["evaluate", "--checkpoint", str(tmp_path)], "evaluate")


def _run(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "uas_sep_env.apps.cli", *argv], capture_output=True, text=True,
                          timeout=300)


def test_a_real_process_exits_2_with_one_line() -> None:
    done = _run("sweep", "quick", "--threads", "0")
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines() == [done.stderr.strip()], done.stderr
    assert "uas-sep sweep: error: argument --threads: must be >= 1, got 0" in done.stderr
    assert "Traceback" not in done.stderr and not done.stdout


def test_output_paths_that_are_directories_fail_before_running(cli_error, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    assert "--out" in cli_error(["demo", "--out", str(tmp_path)], "demo")
    assert "--csv" in cli_error(["evaluate", "--policy", "hold", "--csv", str(tmp_path)], "evaluate")
