"""Resumable JSONL results file: a header line, then one line per finished episode.

Layout::

    {"kind": "header", "format": 2, "fingerprint": "<sha256>", "sweep": {...}, "extra": {...}}
    {"kind": "episode", "fingerprint": "<sha256>", "config": "...", "episode": 0, ..., "check": "<sha256[:16]>"}
    ...

* The header's ``fingerprint`` (:meth:`~uas_sep_env.apps.experiments.spec.SweepDefinition.fingerprint`)
  identifies the sweep definition, the policy and the scenario; a file with another
  fingerprint is refused (:class:`ResultsMismatchError`), never mixed. Every record carries
  the same fingerprint (format 2; format-1 files, whose records have none, are still read
  and resumed).
* NaN values are stored as ``null``; infinities are refused when writing.
* Each record carries ``check``, a digest of its own canonical JSON, and is written with a
  single ``write`` of ``line + "\\n"``, flushed and ``fsync``-ed: a run killed at any moment
  leaves at worst one half-written last line.
* What a file may hold is checked line by line on every read:

  - a line that does not parse (a torn write, a flipped byte, non-finite or absurdly large
    numbers, nesting too deep) or whose check fails is *damaged*: the report skips it, and
    opening the file to resume moves it to ``<results>.dropped`` (appended, never
    overwritten) and rewrites the file without it, so its episode is simply run again;
  - an exact copy of an earlier record, or a repeat of the header with the same fingerprint
    (two partial runs of one sweep concatenated), is dropped the same way (nothing is lost);
  - a record that does not belong to the file -- a second header (concatenated files), a
    record written under another fingerprint, or (given a :class:`RecordPlan`) a
    configuration not in the sweep, an episode index out of range, configuration fields
    that disagree with the key, a second record of the same episode with other values -- is
    refused with :class:`ResultsPlanError` naming its line numbers; nothing is changed.
* A damaged header does not cost the records: they verify on their own. Opening refuses
  with :class:`ResultsHeaderError` (nothing changed) and says how to rebuild it;
  ``ResultsStore.open(..., repair_header=True)`` (``uas-sep sweep ... --repair-header``)
  rebuilds it from the sweep definition when the records' own fingerprints match that
  sweep's, keeping every valid record and moving the damaged line to ``<results>.dropped``.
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
import zlib
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

__all__ = ["ResultsStore", "ResultsMismatchError", "ResultsFileError", "ResultsPlanError",
           "ResultsHeaderError", "RecordPlan", "read_results", "lock_path", "dropped_path", "FORMAT",
           "READABLE_FORMATS"]

logger = logging.getLogger(__name__)

FORMAT = 2
"""Version of the results file layout written (2: every record carries the fingerprint)."""

READABLE_FORMATS: tuple[int, ...] = (1, 2)
"""Layout versions read and resumed."""

_CONFIG_FIELDS = ("filter", "R", "R_max", "alpha_s", "gamma")
_TEXT_FIELDS = frozenset({"kind", "config", "filter", "fingerprint", "check"})
_SHOWN = 8  # problems listed in an error message (all of them are in ResultsPlanError.lines)


class ResultsFileError(ValueError):
    """A results file cannot be used (no valid header, locked by another run, ...)."""


class ResultsMismatchError(ResultsFileError):
    """The results file belongs to a different sweep definition (fingerprint differs)."""


class ResultsPlanError(ResultsFileError):
    """Records that do not belong to the file's sweep (see the module docstring).

    Attributes:
        lines: The offending line numbers (1-based), in file order.
    """

    def __init__(self, message: str, lines: Iterable[int]) -> None:
        super().__init__(message)
        self.lines = tuple(lines)


class ResultsHeaderError(ResultsFileError):
    """The header line is damaged or missing (the records may still be recoverable)."""


@dataclass(frozen=True)
class RecordPlan:
    """Which records a results file may hold: its sweep's configurations and episodes.

    Attributes:
        configs: Configuration key -> its fields (``filter``, ``R``, ``R_max``, ``alpha_s``,
            ``gamma``), which every record of that key must repeat.
        episodes: Episodes per configuration (valid indices ``0 .. episodes - 1``).
        seed: Episode ``k`` flies the traffic seed ``seed + k`` (checked when a record has a
            ``seed``); ``None`` skips the check.
    """

    configs: Mapping[str, Mapping[str, Any]]
    episodes: int
    seed: int | None = None

    @classmethod
    def of(cls, definition: Any) -> RecordPlan:
        """The plan of a :class:`~uas_sep_env.apps.experiments.spec.SweepDefinition`."""
        configs = {c.key: {k: getattr(c, k) for k in _CONFIG_FIELDS} for c in definition.configurations()}
        return cls(configs, int(definition.episodes), int(definition.seed))

    def problem(self, record: Mapping[str, Any]) -> str | None:
        """Why ``record`` (structurally valid) is not part of this plan, or ``None``."""
        key, episode = record["config"], record["episode"]
        fields = self.configs.get(key)
        if fields is None:
            return f"configuration {key!r} is not in the sweep"
        if not 0 <= episode < self.episodes:
            return f"episode {episode} is outside the sweep's 0..{self.episodes - 1}"
        wrong = [f"{k}={record.get(k)!r}" for k, v in fields.items() if k not in record or record[k] != v]
        if wrong:
            return f"its fields {', '.join(wrong)} disagree with its configuration {key!r}"
        if self.seed is not None and "seed" in record and record["seed"] != self.seed + episode:
            return f"its seed {record['seed']!r} is not the sweep's seed {self.seed + episode} of episode {episode}"
        return None


# ---------------------------------------------------------------------- lines
def _canonical(record: dict[str, Any]) -> str:
    return json.dumps(record, sort_keys=True, separators=(",", ":"), allow_nan=False)


def _check(record: dict[str, Any]) -> str:
    body = {k: v for k, v in record.items() if k != "check"}
    return hashlib.sha256(_canonical(body).encode()).hexdigest()[:16]


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"number {text[:20]} is out of range")
    return value


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a JSON number")


def _parse(blob: bytes | str) -> dict[str, Any] | None:
    """A verified record (or header) dict, or ``None`` for a torn or damaged line.

    Strict: UTF-8 only, no ``NaN``/``Infinity`` tokens, no number that overflows a float or
    exceeds Python's integer-digit limit, no nesting deep enough to exhaust the recursion
    limit; then the line's own ``check`` must match.
    """
    try:
        text = blob.decode("utf-8") if isinstance(blob, bytes) else blob
        data = json.loads(text, parse_float=_finite_float, parse_constant=_no_constant)
        if not isinstance(data, dict) or not isinstance(data.get("check"), str):
            return None
        return data if data["check"] == _check(data) else None
    except (ValueError, RecursionError):  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        return None


def _plain(name: str, value: Any) -> Any:
    """NaN -> ``None`` (JSON ``null``), so files stay strict JSON; infinities are refused."""
    if isinstance(value, float) and not math.isfinite(value):
        if math.isnan(value):
            return None
        raise ValueError(f"record field {name!r} is {value}; results files hold finite numbers (NaN as null)")
    return value


def _encode(record: dict[str, Any]) -> str:
    body = {k: _plain(k, v) for k, v in record.items() if k != "check"}
    body["check"] = _check(body)
    return _canonical(body) + "\n"


def _key(record: dict[str, Any]) -> tuple[str, int]:
    return str(record["config"]), int(record["episode"])


def _shape_problem(record: dict[str, Any]) -> str | None:
    """Why a checksummed episode record cannot be one of ours (wrong field types), or ``None``."""
    if not isinstance(record.get("config"), str):
        return "it has no configuration key ('config')"
    episode = record.get("episode")
    if isinstance(episode, bool) or not isinstance(episode, int) or episode < 0:
        return f"its episode index {episode!r} is not an int >= 0"
    for name, value in record.items():
        if name in _TEXT_FIELDS:
            if not isinstance(value, str):
                return f"its field {name!r} is not a string"
        elif value is not None and not isinstance(value, int | float):  # bool is an int
            return f"its field {name!r} holds {type(value).__name__}, not a number or null"
    return None


# ---------------------------------------------------------------------- scanning a file
@dataclass
class _Contents:
    """What a results file holds, line by line (line numbers are 1-based)."""

    header: dict[str, Any] | None = None
    header_problem: str | None = None
    header_name: str | None = None  # the sweep name, read from a damaged header if it parses
    records: list[dict[str, Any]] = field(default_factory=list)
    record_lines: list[int] = field(default_factory=list)
    damaged: list[tuple[int, bytes]] = field(default_factory=list)
    duplicates: int = 0
    foreign: list[tuple[int, str]] = field(default_factory=list)
    newline: bool = True

    @property
    def fingerprint(self) -> str | None:
        return None if self.header is None else self.header.get("fingerprint")


def _read_bytes(path: Path) -> bytes:
    raw = path.read_bytes()
    if path.suffix != ".gz":
        return raw
    try:
        return gzip.decompress(raw)
    except (OSError, EOFError, zlib.error) as exc:
        raise ResultsFileError(f"{path} is not a valid gzip file ({exc}); is the archive complete?") from exc


def _header_name(blob: bytes) -> str | None:
    """The sweep name of a damaged header line, if the line still parses."""
    try:
        data = json.loads(blob.decode("utf-8"))
        name = data["sweep"]["name"]
    except (ValueError, RecursionError, TypeError, KeyError):
        return None
    return name if isinstance(name, str) else None


def _scan(path: Path, fingerprint: str | None = None, plan: RecordPlan | None = None) -> _Contents:
    """Every line of ``path`` judged: header, valid records, damaged lines, exact copies
    dropped, and records that do not belong (to ``plan``, if given; ``fingerprint`` is the
    one records must carry when the header is damaged -- with a valid header, the header's)."""
    out = _Contents()
    lines = _read_bytes(path).split(b"\n")
    if lines[-1] == b"":
        lines.pop()
    else:
        out.newline = False
        logger.warning("%s: last line has no newline (a torn write); it is checked like the rest", path)
    if not lines:
        out.header_problem = "the file is empty"
        return out
    first: dict[tuple[str, int], tuple[dict[str, Any], int]] = {}  # episode key -> (record, line)
    for number, blob in enumerate(lines, start=1):
        data = _parse(blob)
        if number == 1:
            if data is not None and data.get("kind") == "header":
                if data.get("format") not in READABLE_FORMATS:
                    raise ResultsFileError(f"{path} has results format {data.get('format')!r}; this package "
                                           f"reads formats {READABLE_FORMATS}")
                out.header = data
                fingerprint = data.get("fingerprint")
                continue
            out.header_name = _header_name(blob)
            if data is None:
                out.header_problem = ("line 1 is not a valid results header (damaged: it does not parse or its "
                                      "checksum fails)")
                out.damaged.append((1, blob))
                continue
            out.header_problem = f"line 1 is a {data.get('kind')!r} record, not a header (the header is missing)"
        if data is None:
            out.damaged.append((number, blob))
            continue
        if data.get("kind") == "header" and fingerprint is not None and data.get("fingerprint") == fingerprint:
            out.duplicates += 1  # the same sweep's header again (two partial runs merged): a copy
            continue
        why = _belongs(data, fingerprint, out, plan)
        if why is None:
            key = _key(data)
            seen = first.get(key)
            if seen is not None:
                if seen[0] == data:
                    out.duplicates += 1  # an exact copy: dropped, nothing lost
                    continue
                why = f"it repeats configuration {key[0]!r} episode {key[1]} of line {seen[1]} with other values"
            else:
                first[key] = (data, number)
        if why is not None:
            out.foreign.append((number, why))
            continue
        out.records.append(data)
        out.record_lines.append(number)
    return out


def _belongs(data: dict[str, Any], fingerprint: str | None, out: _Contents, plan: RecordPlan | None) -> str | None:
    kind = data.get("kind")
    if kind == "header":  # with another fingerprint (a repeat of this file's is a copy)
        sweep = data.get("sweep")
        name = sweep.get("name") if isinstance(sweep, dict) else None
        return (f"it is a second results header (fingerprint {str(data.get('fingerprint'))[:12]}..., sweep "
                f"{name!r}): results files were concatenated")
    if kind != "episode":
        return f"it is a {kind!r} record, not an episode"
    shape = _shape_problem(data)
    if shape is not None:
        return shape
    own = data.get("fingerprint")
    if own is None:
        if out.header is not None and out.header.get("format", 1) >= 2:
            return "it carries no fingerprint (every record of a format-2 file does)"
    elif fingerprint is not None and own != fingerprint:
        return f"it was written under fingerprint {own[:12]}..., not this file's {fingerprint[:12]}..."
    return None if plan is None else plan.problem(data)


def _apply_plan(contents: _Contents, plan: RecordPlan) -> None:
    """Move the records outside ``plan`` to ``contents.foreign`` (kept in line order)."""
    kept, lines = [], []
    for record, number in zip(contents.records, contents.record_lines, strict=True):
        why = plan.problem(record)
        if why is None:
            kept.append(record)
            lines.append(number)
        else:
            contents.foreign.append((number, why))
    contents.records, contents.record_lines = kept, lines
    contents.foreign.sort()


def _ranges(numbers: list[int]) -> str:
    """``[3, 4, 5, 9]`` -> ``"lines 3-5, 9"``."""
    parts: list[str] = []
    start = prev = numbers[0]
    for n in [*numbers[1:], None]:
        if n is not None and n == prev + 1:
            prev = n
            continue
        parts.append(str(start) if start == prev else f"{start}-{prev}")
        if n is not None:
            start = prev = n
    return ("line " if len(numbers) == 1 else "lines ") + ", ".join(parts)


def _plan_error(path: Path, contents: _Contents) -> ResultsPlanError:
    groups: list[tuple[list[int], str]] = []
    for number, why in contents.foreign:
        if groups and groups[-1][1] == why and groups[-1][0][-1] == number - 1:
            groups[-1][0].append(number)
        else:
            groups.append(([number], why))
    shown = "; ".join(f"{_ranges(lines)}: {why}" for lines, why in groups[:_SHOWN])
    more = f"; and {len(groups) - _SHOWN} more groups" if len(groups) > _SHOWN else ""
    lines = [n for n, _ in contents.foreign]
    return ResultsPlanError(
        f"{path}: {len(lines)} record(s) do not belong to this results file's sweep and are refused "
        f"(nothing was changed): {shown}{more}. Move those lines out (e.g. into their own results "
        "file) or use another results file.", lines)


def _repair_command(path: Path, name: str | None) -> str:
    sweep = name if name in ("paper", "quick") else (f"<the sweep file of {name!r}>" if name else "<sweep file>")
    return f"uas-sep sweep {sweep} --results {path} --repair-header --max-chunks 0"


def _header_error(path: Path, contents: _Contents, fingerprint: str | None = None) -> ResultsHeaderError:
    if contents.header_problem == "the file is empty":
        return ResultsHeaderError(f"{path} is empty: it holds no results header (did the sweep ever start?)")
    n = len(contents.records)
    if n == 0:
        return ResultsHeaderError(
            f"{path}: {contents.header_problem}, and the file has no valid records either: it is not a "
            "results file (or nothing in it can be recovered); nothing was changed. Move it away to start afresh.")
    if fingerprint is None:
        carry = f"{sum(1 for r in contents.records if 'fingerprint' in r)} carry a sweep fingerprint"
    else:
        ours = sum(1 for r in contents.records if r.get("fingerprint") == fingerprint)
        carry = f"{ours} carry this sweep's fingerprint"
    return ResultsHeaderError(
        f"{path}: {contents.header_problem}; the {n} records on later lines verify on their own "
        f"({carry}) and nothing was changed. Rebuild the header from the sweep "
        f"definition, keeping every valid record, with the same sweep and options that wrote the file: "
        f"{_repair_command(path, contents.header_name)} (the records' fingerprints are checked against the "
        f"sweep's, and the damaged line is kept in {dropped_path(path)}).")


def _check_path(path: Path) -> None:
    if path.is_dir():
        raise ResultsFileError(f"results file {path} is a directory; give a .jsonl file path")
    if path.exists() and not path.is_file():
        raise ResultsFileError(f"results file {path} is not a regular file (a device, pipe or socket); "
                               "give a .jsonl file path")


def read_results(path: str | Path, plan: RecordPlan | Callable[[dict[str, Any]], RecordPlan | None] | None = None,
                 ) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Read a results file without modifying it: ``(header, valid unique records)``.

    Damaged lines and exact copies are skipped (with a warning). A ``.gz`` file (e.g. an
    archived ``results.jsonl.gz``) is read the same way.

    Args:
        path: The file.
        plan: The records it may hold, or a function of the header returning it; ``None``
            checks only fingerprints and duplicates.

    Raises:
        FileNotFoundError: no such file.
        ResultsHeaderError: empty file, or a damaged/missing header (the message gives the
            command that rebuilds it).
        ResultsPlanError: records that do not belong (named by line number).
        ResultsFileError: a directory, a device, an unreadable archive, an unknown format.
    """
    path = Path(path)
    _check_path(path)
    if not path.exists():
        raise FileNotFoundError(f"results file not found: {path}")
    contents = _scan(path)
    if contents.header is None:
        raise _header_error(path, contents)
    if callable(plan):
        plan = plan(contents.header)
    if plan is not None:
        _apply_plan(contents, plan)
    if contents.foreign:
        raise _plan_error(path, contents)
    if contents.damaged:
        logger.warning("%s: skipped damaged %s (their episodes are missing from this read)", path,
                       _ranges([n for n, _ in contents.damaged]))
    if contents.duplicates:
        logger.warning("%s: skipped %d exact copies of earlier records", path, contents.duplicates)
    return contents.header, contents.records


def lock_path(path: str | Path) -> Path:
    """The lock file of a results file: ``<results>.lock`` beside it (never replaced)."""
    path = Path(path)
    return path.with_name(path.name + ".lock")


def dropped_path(path: str | Path) -> Path:
    """Where damaged lines removed by a repair are kept: ``<results>.dropped`` (appended)."""
    path = Path(path)
    return path.with_name(path.name + ".dropped")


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
        plan: The records the file may hold (appends outside it are refused).
    """

    def __init__(self, path: Path, handle: TextIO, header: dict[str, Any],
                 records: list[dict[str, Any]], lock: int | None = None, plan: RecordPlan | None = None) -> None:
        self.path = path
        self._handle = handle
        self._lock = lock
        self.header = header
        self.fingerprint = str(header.get("fingerprint"))
        self.plan = plan
        self.records = records
        self.done: set[tuple[str, int]] = {_key(r) for r in records}
        self.appended = 0

    @classmethod
    def open(cls, path: str | Path, fingerprint: str, info: dict[str, Any] | None = None,
             plan: RecordPlan | None = None, repair_header: bool = False) -> ResultsStore:
        """Open (or create) ``path`` for the sweep with ``fingerprint``.

        A new (or empty) file gets a header holding ``fingerprint`` and ``info`` (e.g. the
        sweep definition). An existing file must carry the same fingerprint; its damaged
        lines are moved to :func:`dropped_path` and exact copies dropped, and the file is
        rewritten atomically without them.

        Args:
            path: The ``.jsonl`` file.
            fingerprint: The sweep's fingerprint.
            info: More header fields (a new or rebuilt header).
            plan: The records the file may hold (:class:`RecordPlan`); ``None`` checks only
                fingerprints and duplicates.
            repair_header: Rebuild a damaged or missing header from ``fingerprint`` and
                ``info``, provided the file has valid records and none carries another
                fingerprint.

        Raises:
            ResultsMismatchError: the file (or, with a damaged header, its records) is from
                another sweep definition.
            ResultsPlanError: records that do not belong (named by line number).
            ResultsHeaderError: a damaged header (without ``repair_header``), or nothing to recover.
            ResultsFileError: another run holds the lock, a directory or device as the path, ...
        """
        path = Path(path)
        if path.suffix == ".gz":
            raise ResultsFileError(f"{path}: a compressed results file is read-only; run into a .jsonl file")
        if path.is_symlink():
            path = path.resolve()  # repairs replace the file, not the link
        _check_path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        lock = _acquire_lock(path)
        handle: TextIO | None = None
        try:
            _check_path(path)
            handle = path.open("a+", encoding="utf-8")
            if path.stat().st_size == 0:
                header = {"kind": "header", "format": FORMAT, "fingerprint": fingerprint, **(info or {})}
                cls._write(handle, [header])
                return cls(path, handle, _parse(_encode(header)) or header, [], lock, plan)
            contents = _scan(path, fingerprint, plan)
            header = contents.header
            if header is not None and header.get("fingerprint") != fingerprint:
                raise ResultsMismatchError(
                    f"{path} holds results of a different sweep definition (fingerprint "
                    f"{str(header.get('fingerprint'))[:12]}..., sweep {header.get('sweep', {}).get('name')!r}); "
                    f"this sweep's fingerprint is {fingerprint[:12]}...: refusing to mix them. "
                    "Use another results file, or the same sweep file, policy and scenario.")
            if header is None:
                header = cls._rebuilt_header(path, fingerprint, info, repair_header)
            if contents.foreign:
                raise _plan_error(path, contents)
            if contents.damaged or contents.duplicates or not contents.newline or header is not contents.header:
                handle.close()
                cls._keep_aside(path, contents.damaged)
                cls._rewrite(path, header, contents.records)
                handle = path.open("a+", encoding="utf-8")
            return cls(path, handle, header, contents.records, lock, plan)
        except BaseException:
            if handle is not None:
                handle.close()
            os.close(lock)
            raise

    @staticmethod
    def _rebuilt_header(path: Path, fingerprint: str, info: dict[str, Any] | None,
                        repair_header: bool) -> dict[str, Any]:
        """The header to write in place of a damaged one (only on request, only for records
        that prove -- by their own fingerprints -- to be this sweep's)."""
        contents = _scan(path)  # every verified record, whatever its fingerprint
        if not repair_header or not contents.records:
            raise _header_error(path, contents, fingerprint)
        others = {r["fingerprint"] for r in contents.records if r.get("fingerprint", fingerprint) != fingerprint}
        if others and not any(r.get("fingerprint") == fingerprint for r in contents.records):
            raise ResultsMismatchError(
                f"{path}: the header is damaged and the records were written under fingerprint "
                f"{sorted(others)[0][:12]}...; this sweep's is {fingerprint[:12]}...: refusing to rebuild the "
                "header for another sweep's records. Use the sweep file and options that wrote them.")
        legacy = any("fingerprint" not in r for r in contents.records)
        header = {"kind": "header", "format": 1 if legacy else FORMAT, "fingerprint": fingerprint, **(info or {})}
        logger.warning("%s: rebuilding the damaged header from the sweep definition (%d records kept)",
                       path, len(contents.records))
        return header

    @staticmethod
    def _write(handle: TextIO, items: Iterable[dict[str, Any]]) -> None:
        text = "".join(_encode(r) for r in items)
        if text:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())

    @staticmethod
    def _keep_aside(path: Path, damaged: list[tuple[int, bytes]]) -> None:
        """Append damaged lines to :func:`dropped_path` (durably) before a rewrite removes them."""
        if not damaged:
            return
        aside = dropped_path(path)
        with aside.open("ab") as fh:
            fh.write(b"".join(blob + b"\n" for _, blob in damaged))
            fh.flush()
            os.fsync(fh.fileno())
        logger.warning("%s: %s damaged (their episodes will be run again); kept in %s", path,
                       _ranges([n for n, _ in damaged]), aside)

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
        """Append records not yet in the file (one write, flushed and fsync-ed); each gets
        the file's fingerprint.

        Returns:
            How many were written (records already present are skipped).

        Raises:
            ValueError: a record outside the store's plan, or with an infinite value
                (nothing of the call is written).
        """
        fresh: list[dict[str, Any]] = []
        keys: set[tuple[str, int]] = set()
        for r in records:
            record = {"kind": "episode", **{k: v for k, v in r.items() if k not in ("kind", "fingerprint")},
                      "fingerprint": self.fingerprint}
            problem = _shape_problem({k: _plain(k, v) for k, v in record.items()})
            if problem is None and self.plan is not None:
                problem = self.plan.problem(record)
            if problem is not None:
                raise ValueError(f"refusing to record {record.get('config')!r} episode {record.get('episode')!r}: "
                                 f"{problem}")
            key = _key(record)
            if key in self.done or key in keys:
                continue
            keys.add(key)
            fresh.append(record)
        self._write(self._handle, fresh)
        self.done.update(_key(r) for r in fresh)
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
