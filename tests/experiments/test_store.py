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


def test_lock_survives_a_repair_by_another_opener(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A second sweep that opens the file just before the first one repairs it must never end
    up writing to the replaced (deleted) file: it is refused, and no record any store
    reported as written is missing afterwards."""
    import threading

    from uas_sep_env.experiments import store as store_module

    path = tmp_path / "r.jsonl"
    with ResultsStore.open(path, "f") as store:
        store.append(_records(3))
    with path.open("a") as fh:
        fh.write("a torn line\n")  # the next open repairs (rewrites) the file

    real_flock = store_module.fcntl.flock
    second_reached_lock = threading.Event()
    first_done = threading.Event()

    def flock(fd: int, operation: int) -> None:
        if threading.current_thread().name == "second" and not second_reached_lock.is_set():
            second_reached_lock.set()  # the second sweep has opened what it locks, and waits
            assert first_done.wait(30)
        real_flock(fd, operation)

    monkeypatch.setattr(store_module.fcntl, "flock", flock)
    outcome: dict[str, object] = {}

    def second() -> None:
        try:
            with ResultsStore.open(path, "f") as other:
                outcome["written"] = other.append(_records(6, "none R=0.5"))
        except ResultsFileError as exc:
            outcome["refused"] = str(exc)

    thread = threading.Thread(target=second, name="second")
    thread.start()
    assert second_reached_lock.wait(30)
    first = ResultsStore.open(path, "f")  # repairs the torn line while the second one waits
    assert first.append(_records(4)) == 1
    first_done.set()
    thread.join(30)
    first.close()
    monkeypatch.undo()
    _, records = read_results(path)
    keys = {(r["config"], r["episode"]) for r in records}
    assert {("none R=0", k) for k in range(4)} <= keys
    if "written" in outcome:  # allowed only if its records really are in the file
        assert {("none R=0.5", k) for k in range(6)} <= keys
    else:
        assert "another sweep" in str(outcome["refused"])


def test_lock_is_released_and_repair_is_atomic(tmp_path: Path) -> None:
    path = tmp_path / "r.jsonl"
    with ResultsStore.open(path, "f") as store:
        store.append(_records(2))
    inode = path.stat().st_ino
    with path.open("a") as fh:
        fh.write('{"kind": "episode", "torn')
    with ResultsStore.open(path, "f") as store:
        assert store.done == {("none R=0", 0), ("none R=0", 1)}
        assert path.stat().st_ino != inode  # replaced as a whole, never rewritten in place
        with pytest.raises(ResultsFileError, match="another sweep"):
            ResultsStore.open(path, "f")
    assert not list(tmp_path.glob("*.tmp"))
    with ResultsStore.open(path, "f") as store:  # released on close
        assert len(store.done) == 2
