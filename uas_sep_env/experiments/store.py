"""Resumable JSONL results file: a header line, then one line per finished episode.

Layout::

    {"kind": "header", "format": 1, "fingerprint": "<sha256>", "sweep": {...}, "extra": {...}}
    {"kind": "episode", "config": "...", "episode": 0, ..., "check": "<sha256[:16]>"}
    ...

* The header's ``fingerprint`` (:meth:`~uas_sep_env.experiments.spec.SweepDefinition.fingerprint`)
  identifies the sweep definition, the policy and the scenario; a file with another
  fingerprint is refused (:class:`ResultsMismatchError`), never mixed.
* NaN values are stored as ``null``.
* Each record carries ``check``, a digest of its own canonical JSON, and is written with a
  single ``write`` of ``line + "\\n"``, flushed and ``fsync``-ed: a run killed at any moment
  leaves at worst one half-written last line. On opening, lines that do not parse or whose
  check fails (a torn write, a corrupted byte) and duplicate ``(config, episode)`` records
  are dropped (logged) and the file is rewritten atomically without them, so those
  episodes are simply run again.
* One writer at a time: a writer holds an exclusive ``fcntl.flock`` on a lock file beside the
  results (``<results>.lock``), taken *before* the results file is opened and held until
  :meth:`ResultsStore.close`. The lock file is never replaced or deleted, so a repair
  (which replaces the results file) cannot leave a second writer holding a lock on, and
  appending to, a deleted inode.
* Repairs are atomic: the cleaned file is written to a temporary file beside the results,
  flushed and ``fsync``-ed, then moved over the results with ``os.replace`` and the folder is
  ``fsync``-ed; a crash leaves either the old or the new file, never a mix.
"""

from __future__ import annotations

import fcntl
import gzip
import hashlib
import json
import logging
import math
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, TextIO

__all__ = ["ResultsStore", "ResultsMismatchError", "ResultsFileError", "read_results", "lock_path", "FORMAT"]

logger = logging.getLogger(__name__)

FORMAT = 1
"""Version of the results file layout."""


class ResultsFileError(ValueError):
    """A results file cannot be used (no valid header, locked by another run, ...)."""


class ResultsMismatchError(ResultsFileError):
    """The results file belongs to a different sweep definition (fingerprint differs)."""


def _canonical(record: dict[str, Any]) -> str:
    return json.dumps(record, sort_keys=True, separators=(",", ":"), allow_nan=False)


def _check(record: dict[str, Any]) -> str:
    body = {k: v for k, v in record.items() if k != "check"}
    return hashlib.sha256(_canonical(body).encode()).hexdigest()[:16]


def _parse(line: str) -> dict[str, Any] | None:
    """A verified record (or header) dict, or ``None`` for a torn/corrupt line."""
    try:
        data = json.loads(line)
    except (json.JSONDecodeError, UnicodeDecodeError):
        return None
    if not isinstance(data, dict) or data.get("check") != _check(data):
        return None
    return data


def _plain(value: Any) -> Any:
    """NaN -> ``None`` (JSON ``null``), so files stay strict JSON."""
    return None if isinstance(value, float) and math.isnan(value) else value


def _encode(record: dict[str, Any]) -> str:
    body = {k: _plain(v) for k, v in record.items() if k != "check"}
    body["check"] = _check(body)
    return _canonical(body) + "\n"


def _key(record: dict[str, Any]) -> tuple[str, int]:
    return str(record["config"]), int(record["episode"])


def _scan(path: Path) -> tuple[dict[str, Any] | None, list[dict[str, Any]], int]:
    """``(header or None, unique valid records, lines dropped)``."""
    header: dict[str, Any] | None = None
    records: list[dict[str, Any]] = []
    seen: set[tuple[str, int]] = set()
    dropped = 0
    raw = gzip.decompress(path.read_bytes()) if path.suffix == ".gz" else path.read_bytes()
    lines = raw.split(b"\n")
    if lines and lines[-1] == b"":
        lines.pop()
    elif lines:
        logger.warning("%s: last line has no newline (a torn write); it is checked like the rest", path)
    for number, blob in enumerate(lines):
        data = _parse(blob.decode("utf-8", errors="replace"))
        if number == 0:
            if data is None or data.get("kind") != "header":
                raise ResultsFileError(f"{path}: the first line is not a valid results header; "
                                       "refusing to overwrite it (move the file away to start afresh)")
            header = data
            continue
        if data is None or data.get("kind") != "episode":
            dropped += 1
            logger.warning("%s: line %d is torn or corrupt; its episode will be run again", path, number + 1)
            continue
        key = _key(data)
        if key in seen:
            dropped += 1
            logger.warning("%s: line %d duplicates %s; dropped", path, number + 1, key)
            continue
        seen.add(key)
        records.append(data)
    return header, records, dropped


def lock_path(path: str | Path) -> Path:
    """The lock file of a results file: ``<results>.lock`` beside it (never replaced)."""
    path = Path(path)
    return path.with_name(path.name + ".lock")


def _acquire_lock(path: Path) -> int:
    """Take the exclusive, non-blocking lock of ``path``; returns the lock file's descriptor."""
    lock = lock_path(path)
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise ResultsFileError(f"cannot create the lock file {lock}: {exc.strerror}") from exc
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError as exc:
        os.close(fd)
        raise ResultsFileError(f"{path} is being written by another sweep process "
                               f"(it holds the lock {lock}); wait for it to finish or use another "
                               "results file") from exc
    except BaseException:
        os.close(fd)
        raise
    return fd


def _fsync_folder(folder: Path) -> None:
    """Make a rename in ``folder`` durable."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def read_results(path: str | Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Read a results file without modifying it: ``(header, valid unique records)``.

    Torn, corrupt and duplicate lines are skipped (with a warning). A ``.gz`` file (e.g. an
    archived ``results.jsonl.gz``) is read the same way.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"results file not found: {path}")
    header, records, _ = _scan(path)
    assert header is not None
    return header, records


class ResultsStore:
    """Append-only, crash-safe store of per-episode records for one sweep.

    Use as a context manager::

        with ResultsStore.open(path, fingerprint, header_info) as store:
            store.done            # {(config key, episode)} already recorded
            store.append(records)

    Args:
        path: The ``.jsonl`` file.
        handle: Open append handle.
        header: The header dict.
        records: The valid records found on opening.
        lock: Descriptor of the held lock file (released by :meth:`close`).
    """

    def __init__(self, path: Path, handle: TextIO, header: dict[str, Any],
                 records: list[dict[str, Any]], lock: int | None = None) -> None:
        self.path = path
        self._handle = handle
        self._lock = lock
        self.header = header
        self.records = records
        self.done: set[tuple[str, int]] = {_key(r) for r in records}
        self.appended = 0

    @classmethod
    def open(cls, path: str | Path, fingerprint: str, info: dict[str, Any] | None = None) -> ResultsStore:
        """Open (or create) ``path`` for the sweep with ``fingerprint``.

        A new file gets a header holding ``fingerprint`` and ``info`` (e.g. the sweep
        definition). An existing file must carry the same fingerprint; its torn, corrupt or
        duplicate lines are dropped and the file is rewritten without them.

        Raises:
            ResultsMismatchError: the file is from another sweep definition.
            ResultsFileError: the file has no valid header, or another run holds its lock.
        """
        path = Path(path)
        if path.suffix == ".gz":
            raise ResultsFileError(f"{path}: a compressed results file is read-only; run into a .jsonl file")
        path.parent.mkdir(parents=True, exist_ok=True)
        lock = _acquire_lock(path)
        handle: TextIO | None = None
        try:
            handle = path.open("a+", encoding="utf-8")
            if path.stat().st_size == 0:
                header = {"kind": "header", "format": FORMAT, "fingerprint": fingerprint, **(info or {})}
                cls._write(handle, [header])
                return cls(path, handle, _parse(_encode(header)) or header, [], lock)
            header, records, dropped = _scan(path)
            assert header is not None
            if header.get("fingerprint") != fingerprint:
                raise ResultsMismatchError(
                    f"{path} holds results of a different sweep definition (fingerprint "
                    f"{str(header.get('fingerprint'))[:12]}..., sweep {header.get('sweep', {}).get('name')!r}); "
                    f"this sweep's fingerprint is {fingerprint[:12]}...: refusing to mix them. "
                    "Use another results file, or the same sweep file, policy and scenario.")
            if header.get("format") != FORMAT:
                raise ResultsFileError(f"{path} has results format {header.get('format')!r}; expected {FORMAT}")
            if dropped or not path.read_bytes().endswith(b"\n"):
                handle.close()
                cls._rewrite(path, header, records)
                handle = path.open("a+", encoding="utf-8")
            return cls(path, handle, header, records, lock)
        except BaseException:
            if handle is not None:
                handle.close()
            os.close(lock)
            raise

    @staticmethod
    def _write(handle: TextIO, items: Iterable[dict[str, Any]]) -> None:
        text = "".join(_encode(r) for r in items)
        if text:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())

    @staticmethod
    def _rewrite(path: Path, header: dict[str, Any], records: list[dict[str, Any]]) -> None:
        """Replace ``path`` atomically by the header and ``records`` (the caller holds the lock)."""
        tmp = path.with_name(path.name + ".tmp")
        with tmp.open("w", encoding="utf-8") as fh:
            fh.write(_encode(header))
            for r in records:
                fh.write(_encode(r))
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        _fsync_folder(path.parent)
        logger.warning("%s: rewritten with %d valid records", path, len(records))

    def append(self, records: Iterable[dict[str, Any]]) -> int:
        """Append records not yet in the file (one write, flushed and fsync-ed).

        Returns:
            How many were written (records already present are skipped).
        """
        fresh = []
        for r in records:
            record = {"kind": "episode", **{k: v for k, v in r.items() if k != "kind"}}
            key = _key(record)
            if key in self.done:
                continue
            self.done.add(key)
            fresh.append(record)
        self._write(self._handle, fresh)
        self.records.extend(fresh)
        self.appended += len(fresh)
        return len(fresh)

    def close(self) -> None:
        """Close the file, then release the lock."""
        if not self._handle.closed:
            self._handle.close()
        if self._lock is not None:
            os.close(self._lock)  # closing the descriptor releases the flock
            self._lock = None

    def __enter__(self) -> ResultsStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __iter__(self) -> Iterator[dict[str, Any]]:
        return iter(self.records)


def finite(value: Any) -> float:
    """``value`` as a float (``None`` -> NaN)."""
    return math.nan if value is None else float(value)
