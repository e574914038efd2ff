"""Two results files compared record by record (``uas-sep compare``)."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import pytest

from uas_sep_env.apps.cli import main
from uas_sep_env.apps.experiments import ResultsStore, read_results
from uas_sep_env.apps.experiments.compare import compare_records, compare_results


def _records(config: str = "none R=0", episodes: int = 6, nmac: int = 1) -> list[dict]:
    return [{"config": config, "episode": k, "nmac_count": nmac + k % 2, "mean_min_separation_m": 300.0 + k,
             "completed_fraction": 1.0, "mean_delay_s": 10.0, "override_rate": math.nan}
            for k in range(episodes)]


def test_same_records_in_another_order_and_nan_as_null_are_the_same() -> None:
    a = _records() + _records("action R=0", 3)
    b = [dict(r, override_rate=None, kind="episode", check="x", fingerprint="f") for r in reversed(a)]
    result = compare_records(a, b)
    assert result.same and result.common == result.identical == 9 and not result.paired
    assert "9 identical, 0 differ" in result.describe()


def test_a_differing_field_missing_records_and_the_paired_interval() -> None:
    a = _records() + _records("action R=0", 3)
    b = [dict(r) for r in a[:-1]] + _records("extra", 1)
    b[2]["mean_min_separation_m"] += 1e-4           # a last-bits change in one episode
    for r in b[6:8]:
        r["nmac_count"] = 0                          # fewer NMACs in two episodes of another configuration
    result = compare_records(a, b)
    assert not result.same
    assert result.only_a == (("action R=0", 2),) and result.only_b == (("extra", 0),)
    assert result.differing == ((("action R=0", 0), ("nmac_count",)), (("action R=0", 1), ("nmac_count",)),
                                (("none R=0", 2), ("mean_min_separation_m",)))
    assert result.field_counts() == {"nmac_count": 2, "mean_min_separation_m": 1}
    nmac = result.paired[("action R=0", "nmac_count")]
    assert nmac.n == 2 and nmac.mean == pytest.approx(-1.5)      # B - A over the common episodes
    separation = result.paired[("none R=0", "mean_min_separation_m")]
    assert separation.low <= 0.0 <= separation.high                # one episode's 1e-4 m: within the interval
    assert ("none R=0", "nmac_count") in result.paired and ("extra", "nmac_count") not in result.paired
    assert "2 only" not in result.describe() and "1 only in A, 1 only in B" in result.describe()


def test_a_side_with_an_episode_twice_is_refused() -> None:
    with pytest.raises(ValueError, match="twice"):
        compare_records(_records() + _records()[:1], _records())


def test_command_compares_files_and_exits_1_when_they_differ(tiny_results: Path, tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    copy = tmp_path / "copy.jsonl"
    shutil.copyfile(tiny_results, copy)
    assert compare_results(tiny_results, copy).same
    assert main(["compare", str(tiny_results), str(copy)]) == 0
    assert "0 differ" in capsys.readouterr().out
    header, records = read_results(tiny_results)
    changed = tmp_path / "changed.jsonl"
    records[4]["nmac_count"] += 1
    with ResultsStore.open(changed, header["fingerprint"]) as store:
        store.append(records)
    assert main(["compare", str(tiny_results), str(changed)]) == 1
    out = capsys.readouterr().out
    assert "1 differ" in out and "nmac_count 1" in out and f"episode {records[4]['episode']}" in out
    assert main(["compare", str(tiny_results), str(tmp_path / "missing.jsonl")]) == 2
    part = tmp_path / "part.jsonl"
    with ResultsStore.open(part, header["fingerprint"]) as store:
        store.append(read_results(tiny_results)[1][:5])
    assert main(["compare", str(tiny_results), str(part)]) == 1            # records missing from B
    assert main(["compare", str(tiny_results), str(part), "--slice"]) == 0  # ... are no difference for a slice
    assert main(["compare", str(part), str(tiny_results), "--slice"]) == 1  # B holds records A lacks
