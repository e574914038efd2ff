"""Report generation on a tiny results file: the expected figures and Table I."""

from __future__ import annotations

from pathlib import Path

import pytest

from uas_sep_env.apps.cli import main
from uas_sep_env.apps.experiments import load_results, write_report
from uas_sep_env.apps.experiments.stats import estimate

EXPECTED = {"fig_action_filter.png", "fig_observation_filter.png", "fig_cbf_rates.png", "fig_compare_rmax04.png",
            "fig_tradeoff.png", "table1.md", "summary.md", "configurations.csv"}


def test_report_files_and_table(tiny_results: Path, tmp_path: Path) -> None:
    written = write_report(tiny_results, tmp_path)
    assert {p.name for p in written} == EXPECTED  # one R_max at 0.7: no alpha-sensitivity figure
    for p in written:
        assert p.stat().st_size > 0
        if p.suffix == ".png":
            assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = (tmp_path / "table1.md").read_text()
    results = load_results(tiny_results)
    for r in (0.0, 0.5):
        un = estimate(x["nmac_count"] for x in results.records("none", r))
        fi = estimate(x["nmac_count"] for x in results.records("observation", r, 0.7, 5.0))
        row = next(line for line in table.splitlines() if line.startswith(f"| {r:.2f} |"))
        assert f"{un.mean:.2f} ± {un.se:.2f}" in row and f"{fi.mean:.2f} ± {fi.se:.2f}" in row
    assert "**Mean** (all 2 R)" in table and "Mean min. separation (m)" in table
    assert "| 0.24 | 0.02 |" in table  # the paper's mean row beside ours
    rows = (tmp_path / "configurations.csv").read_text().splitlines()
    assert len(rows) == 1 + len(results.groups) and rows[0].startswith("filter,R,R_max,alpha_s,episodes")
    summary = (tmp_path / "summary.md").read_text()
    assert summary.count("\n| action |") == 2 and summary.count("\n| observation |") == 2


def test_report_reads_gzipped_results(tiny_results: Path, tmp_path: Path) -> None:
    import gzip

    archived = tmp_path / "tiny.jsonl.gz"
    archived.write_bytes(gzip.compress(tiny_results.read_bytes()))
    assert load_results(archived).groups == load_results(tiny_results).groups


def test_report_command(tiny_results: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["report", str(tiny_results), "--out-dir", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    assert "Table I" in out and (tmp_path / "out" / "fig_tradeoff.png").is_file()


def test_sweep_command_rejects_bad_file_before_running(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nR = [0.0]\nfilters = ["none"]\nepisodez = 3\n')
    assert main(["sweep", str(bad), "--results", str(tmp_path / "r.jsonl")]) == 2
    assert "unknown keys ['episodez']" in capsys.readouterr().err
    assert not (tmp_path / "r.jsonl").exists()


def test_sweep_command_dry_run(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sweep", "paper", "--dry-run", "--policy", "hold"]) == 0
    assert "357 configurations x 100 episodes = 35700 episodes" in capsys.readouterr().out
