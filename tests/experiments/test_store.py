"""The results file: header fingerprint, torn and corrupt lines, duplicates, locking."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from uas_sep_env.apps.experiments import ResultsFileError, ResultsMismatchError, ResultsStore, read_results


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

    from uas_sep_env.apps.experiments import store as store_module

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


# ---------------------------------------------------------------------- records outside the plan
def _sealed(record: dict) -> str:
    """A line with a valid checksum, as a tool (or another sweep) would have written it."""
    from uas_sep_env.apps.experiments.store import _encode

    return _encode({k: v for k, v in record.items() if k != "check"})


def _tiny_lines(tiny_results: Path) -> tuple[list[str], dict, list[dict]]:
    lines = tiny_results.read_text().splitlines(keepends=True)
    return lines, json.loads(lines[0]), [json.loads(line) for line in lines[1:]]


def _refused_everywhere(path: Path, sweep, match: str) -> None:  # type: ignore[no-untyped-def]
    from uas_sep_env.apps.experiments import load_results, run_sweep

    before = path.read_bytes()
    with pytest.raises(ResultsFileError, match=match):
        load_results(path)  # the report
    with pytest.raises(ResultsFileError, match=match):
        run_sweep(sweep, path, workers=1, progress=False)  # the resume
    assert path.read_bytes() == before  # nothing repaired away


def test_concatenated_results_of_another_sweep_are_refused(tiny_results: Path, tiny_sweep, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """``cat mine.jsonl theirs.jsonl``: another policy's header and records after ours."""
    lines, header, records = _tiny_lines(tiny_results)
    theirs = [_sealed({**header, "fingerprint": "0" * 64})]
    for r in records:
        theirs.append(_sealed({**r, "fingerprint": "0" * 64, "nmac_count": r["nmac_count"] + 1,
                               "episode": r["episode"] + 3, "seed": r["seed"] + 3}))
    path = tmp_path / "cat.jsonl"
    path.write_text("".join(lines + theirs))
    second_header = len(lines) + 1
    _refused_everywhere(path, tiny_sweep, rf"line {second_header}\b")


def test_headerless_records_of_another_fingerprint_are_refused(tiny_results: Path, tiny_sweep,  # type: ignore[no-untyped-def]
                                                               tmp_path: Path) -> None:
    """``tail -n +2 theirs.jsonl >> mine.jsonl``: records written under another fingerprint."""
    lines, header, records = _tiny_lines(tiny_results)
    theirs = [_sealed({**r, "fingerprint": "0" * 64, "episode": r["episode"] + 3, "seed": r["seed"] + 3})
              for r in records[:4]]
    path = tmp_path / "tail.jsonl"
    path.write_text("".join(lines + theirs))
    first = len(lines) + 1
    _refused_everywhere(path, tiny_sweep, rf"lines {first}-{first + 3}\b")


@pytest.mark.parametrize("change", ["unknown config", "episode out of range", "fields disagree",
                                    "conflicting duplicate", "no fingerprint"])
def test_records_outside_the_plan_are_refused_with_their_line(tiny_results: Path, tiny_sweep, tmp_path: Path,  # type: ignore[no-untyped-def]
                                                             change: str) -> None:
    lines, header, records = _tiny_lines(tiny_results)
    r = dict(records[0])
    if change == "unknown config":
        r.update(config="none R=0.3", filter="none", R=0.3, R_max=None, alpha_s=None, gamma=None)
    elif change == "episode out of range":
        r.update(episode=tiny_sweep.episodes, seed=tiny_sweep.seed + tiny_sweep.episodes)
    elif change == "fields disagree":
        r = dict(next(x for x in records if x["config"] == "none R=0" and x["episode"] == 0))
        lines = [lines[0]] + [line for line, x in zip(lines[1:], records, strict=True) if x is not r
                              and not (x["config"] == "none R=0" and x["episode"] == 0)]
        r["R"] = 0.5  # the key says R=0 but the record says 0.5
    elif change == "conflicting duplicate":
        r["nmac_count"] += 1
    else:
        r.pop("fingerprint", None)
    path = tmp_path / "extra.jsonl"
    path.write_text("".join(lines) + _sealed(r))
    _refused_everywhere(path, tiny_sweep, rf"line {len(lines) + 1}\b")


# ---------------------------------------------------------------------- parsing
@pytest.mark.parametrize("bad", [
    '{"kind":"episode","config":"none R=0","episode":1,"nmac_count":NaN,"check":"0"}',
    '{"kind":"episode","config":"none R=0","episode":1,"nmac_count":-Infinity,"check":"0"}',
    '{"kind":"episode","config":"none R=0","episode":1,"nmac_count":1e400,"check":"0"}',
    '{"kind":"episode","config":"none R=0","episode":1,"nmac_count":' + "9" * 5000 + ',"check":"0"}',
    "[" * 100_000 + "]" * 100_000,
    '{"a":' * 50_000 + "1" + "}" * 50_000,
    "\udcff\x00 not utf-8",
])
def test_non_finite_huge_and_deep_lines_are_corrupt_not_fatal(tmp_path: Path, bad: str) -> None:
    path = tmp_path / "r.jsonl"
    with ResultsStore.open(path, "f") as store:
        store.append(_records(3))
    lines = path.read_bytes().splitlines(keepends=True)
    lines[2] = bad.encode("utf-8", errors="surrogateescape") + b"\n"  # episode 1's line is damaged
    path.write_bytes(b"".join(lines))
    _, records = read_results(path)  # the report skips it
    assert [r["episode"] for r in records] == [0, 2]
    with ResultsStore.open(path, "f") as store:  # the resume drops it and runs episode 1 again
        assert store.done == {("none R=0", 0), ("none R=0", 2)}
    kept = path.with_name(path.name + ".dropped").read_bytes()
    assert lines[2] in kept  # the damaged line is kept aside, never destroyed


def _flip_header(path: Path, at: str) -> bytes:
    data = path.read_bytes()
    end = data.index(b"\n")
    i = data.index(at.encode(), 0, end) + len(at)
    damaged = data[:i] + bytes([data[i] ^ 0x01]) + data[i + 1:]
    path.write_bytes(damaged)
    return data


@pytest.mark.parametrize("at", ['"fingerprint":"', '{'])
def test_damaged_header_is_rebuilt_on_request_losing_nothing(tmp_path: Path, at: str) -> None:
    path = tmp_path / "r.jsonl"
    with ResultsStore.open(path, "f", {"sweep": {"name": "t"}}) as store:
        store.append(_records(5))
    original = _flip_header(path, at if at != "{" else "")
    damaged = path.read_bytes()
    with pytest.raises(ResultsFileError, match="--repair-header") as info:
        ResultsStore.open(path, "f", {"sweep": {"name": "t"}})
    assert "5 records" in str(info.value) and "move the file away" not in str(info.value)
    with pytest.raises(ResultsFileError, match="--repair-header"):
        read_results(path)
    assert path.read_bytes() == damaged  # nothing changed without the flag
    with pytest.raises(ResultsMismatchError):  # the records prove whose file it is
        ResultsStore.open(path, "g", repair_header=True)
    with ResultsStore.open(path, "f", {"sweep": {"name": "t"}}, repair_header=True) as store:
        assert len(store.done) == 5
    assert path.read_bytes() == original  # the header is rebuilt exactly, every record kept
    assert damaged.split(b"\n")[0] in path.with_name(path.name + ".dropped").read_bytes()


def test_garbage_file_is_not_rebuilt_even_on_request(tmp_path: Path) -> None:
    path = tmp_path / "r.jsonl"
    path.write_text("this is not a results file\nnor is this\n")
    with pytest.raises(ResultsFileError, match="no valid records"):
        ResultsStore.open(path, "f", repair_header=True)
    assert path.read_text() == "this is not a results file\nnor is this\n"


def test_empty_and_special_files_are_clear_errors(tmp_path: Path) -> None:
    empty = tmp_path / "empty.jsonl"
    empty.write_text("")
    with pytest.raises(ResultsFileError, match="is empty"):
        read_results(empty)
    with pytest.raises(ResultsFileError, match="not a regular file"):
        read_results("/dev/null")
    with pytest.raises(ResultsFileError, match="not a regular file"):
        ResultsStore.open("/dev/null", "f")
    with pytest.raises(ResultsFileError, match="is a directory"):
        ResultsStore.open(tmp_path, "f")
    broken = tmp_path / "r.jsonl.gz"
    broken.write_bytes(b"\x1f\x8b\x08 not really gzip")
    with pytest.raises(ResultsFileError, match="gzip"):
        read_results(broken)


def test_sweep_command_repairs_a_damaged_header(tiny_results: Path, tmp_path: Path) -> None:
    from uas_sep_env.apps.cli import main
    from uas_sep_env.apps.experiments import load_results

    from .conftest import TINY_SWEEP

    path = tmp_path / "tiny.jsonl"
    path.write_bytes(tiny_results.read_bytes())
    original = _flip_header(path, '"fingerprint":"')
    command = r"uas-sep sweep <the sweep file of 'tiny'> --results .* --repair-header"
    with pytest.raises(ResultsFileError, match=command):
        load_results(path)
    assert main(["sweep", str(TINY_SWEEP), "--results", str(path), "--repair-header", "--max-chunks", "0",
                 "--workers", "1", "--quiet"]) == 0
    assert path.read_bytes() == original
    assert load_results(path).episodes == 30


def test_two_partial_runs_of_one_sweep_concatenated_merge(tiny_results: Path, tiny_sweep, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """``cat part1.jsonl part2.jsonl`` of the same sweep (same fingerprint): the repeated
    header and exact copies are dropped, the union is kept, nothing is refused."""
    from uas_sep_env.apps.experiments import load_results, run_sweep

    lines = tiny_results.read_text().splitlines(keepends=True)
    path = tmp_path / "merged.jsonl"
    path.write_text("".join(lines[:20]) + lines[0] + "".join(lines[10:]))
    assert load_results(path).episodes == 30
    summary = run_sweep(tiny_sweep, path, workers=1, progress=False)
    assert (summary.skipped, summary.run) == (30, 0)
    assert path.read_text() == tiny_results.read_text()
