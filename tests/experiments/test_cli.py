"""``uas-sep sweep`` / ``uas-sep report`` on bad results files: one line, exit status 2."""

from __future__ import annotations

import json
from pathlib import Path

from uas_sep_env.apps.experiments import ResultsStore

from .conftest import TINY_SWEEP

SWEEP = [str(TINY_SWEEP), "--workers", "1", "--quiet"]


def test_dev_null_and_directories_as_results(cli_error, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    line = cli_error(["sweep", *SWEEP, "--results", "/dev/null"], "sweep")
    assert "/dev/null is not a regular file" in line
    assert "is a directory" in cli_error(["sweep", *SWEEP, "--results", str(tmp_path)], "sweep")


def test_a_held_lock_is_one_line(cli_error, tiny_results: Path, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "held.jsonl"
    path.write_bytes(tiny_results.read_bytes())
    fingerprint = json.loads(path.read_text().splitlines()[0])["fingerprint"]
    with ResultsStore.open(path, fingerprint):  # another sweep is running on this file
        line = cli_error(["sweep", *SWEEP, "--results", str(path)], "sweep")
    assert "being written by another sweep process" in line


def test_a_fingerprint_mismatch_is_one_line(cli_error, tiny_results: Path, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "other.jsonl"
    path.write_bytes(tiny_results.read_bytes())
    line = cli_error(["sweep", *SWEEP, "--episodes", "2", "--results", str(path)], "sweep")
    assert "different sweep definition" in line
    assert path.read_bytes() == tiny_results.read_bytes()


def test_bad_checkpoint_in_a_sweep_is_one_line(cli_error, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00" * 64)
    line = cli_error(["sweep", *SWEEP, "--policy", "ppo", "--checkpoint", str(bad), "--results",
                      str(tmp_path / "r.jsonl")], "sweep")
    assert "was rejected" in line and not (tmp_path / "r.jsonl").exists()


def test_report_on_bad_results_files(cli_error, tiny_results: Path, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    empty = tmp_path / "empty.jsonl"
    empty.write_text("")
    assert "is empty" in cli_error(["report", str(empty)], "report")
    assert "not found" in cli_error(["report", str(tmp_path / "missing.jsonl")], "report")
    assert "is a directory" in cli_error(["report", str(tmp_path)], "report")
    assert "/dev/null is not a regular file" in cli_error(["report", "/dev/null"], "report")
    header_only = tmp_path / "header.jsonl"
    header_only.write_text(tiny_results.read_text().splitlines(keepends=True)[0])
    assert "no episode records" in cli_error(["report", str(header_only), "--out-dir", str(tmp_path / "o")],
                                             "report")
    from uas_sep_env.apps.experiments.store import _encode

    lines = tiny_results.read_text().splitlines(keepends=True)
    other = {k: v for k, v in json.loads(lines[0]).items() if k != "check"}
    other["fingerprint"] = "f" * 64
    mixed = tmp_path / "mixed.jsonl"
    mixed.write_text("".join(lines) + _encode(other) + "".join(lines[1:]))
    line = cli_error(["report", str(mixed)], "report")
    assert f"line {len(lines) + 1}: it is a second results header" in line and "concatenated" in line
