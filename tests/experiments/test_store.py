"""The results file: header fingerprint, torn and corrupt lines, duplicates, locking."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from uas_sep_env.experiments import ResultsFileError, ResultsMismatchError, ResultsStore, read_results


def _records(n: int, config: str = "none R=0") -> list[dict]:
    return [{"config": config, "episode": k, "nmac_count": k, "override_rate": float("nan")} for k in range(n)]


def test_roundtrip_and_nan_as_null(tmp_path: Path) -> None:
    path = tmp_path / "r.jsonl"
    with ResultsStore.open(path, "f1", {"sweep": {"name": "t"}}) as store:
        assert store.done == set()
        assert store.append(_records(3)) == 3
        assert store.append(_records(3)) == 0  # already there
    text = path.read_text()
    assert "NaN" not in text and "null" in text
    for line in text.splitlines():
        json.loads(line)  # strict JSON
    header, records = read_results(path)
    assert header["fingerprint"] == "f1" and header["sweep"] == {"name": "t"}
    assert [r["episode"] for r in records] == [0, 1, 2]


def test_other_sweep_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "r.jsonl"
    with ResultsStore.open(path, "f1") as store:
        store.append(_records(2))
    before = path.read_bytes()
    with pytest.raises(ResultsMismatchError, match="different sweep definition"):
        ResultsStore.open(path, "f2")
    assert path.read_bytes() == before


def test_torn_last_line_is_dropped_and_redone(tmp_path: Path) -> None:
    path = tmp_path / "r.jsonl"
    with ResultsStore.open(path, "f") as store:
        store.append(_records(3))
    full = path.read_bytes()
    path.write_bytes(full[: len(full) - 25])  # a write cut short by a kill
    with ResultsStore.open(path, "f") as store:
        assert store.done == {("none R=0", 0), ("none R=0", 1)}
        store.append(_records(3))
    _, records = read_results(path)
    assert [r["episode"] for r in records] == [0, 1, 2]
    assert path.read_bytes() == full


def test_corrupt_middle_line_and_duplicates(tmp_path: Path) -> None:
    path = tmp_path / "r.jsonl"
    with ResultsStore.open(path, "f") as store:
        store.append(_records(4))
    lines = path.read_text().splitlines(keepends=True)
    lines[2] = lines[2].replace('"nmac_count":1', '"nmac_count":7')  # bit rot: check fails
    lines.append(lines[3])  # a duplicate record
    path.write_text("".join(lines))
    with ResultsStore.open(path, "f") as store:
        assert store.done == {("none R=0", 0), ("none R=0", 2), ("none R=0", 3)}
    assert len(path.read_text().splitlines()) == 4  # rewritten: header + 3 valid records


def test_bad_header_is_not_overwritten(tmp_path: Path) -> None:
    path = tmp_path / "r.jsonl"
    path.write_text("this is not a results file\n")
    with pytest.raises(ResultsFileError, match="not a valid results header"):
        ResultsStore.open(path, "f")
    assert path.read_text() == "this is not a results file\n"


def test_one_writer_at_a_time(tmp_path: Path) -> None:
    path = tmp_path / "r.jsonl"
    with ResultsStore.open(path, "f"), pytest.raises(ResultsFileError, match="another sweep process"):
        ResultsStore.open(path, "f")
    with ResultsStore.open(path, "f"):
        pass
