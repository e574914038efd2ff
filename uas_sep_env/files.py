"""The package's small files: reading structured inputs (scenarios, sweep definitions) and
writing outputs safely (:func:`check_output`, :func:`atomic_output`, :func:`staged_directory`:
an existing file is replaced only when asked, and a file is never seen half-written)."""

from __future__ import annotations

import codecs
import json
import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import tomllib

__all__ = ["json_safe", "read_json_or_toml", "read_text", "parse_table", "MAX_INPUT_BYTES", "check_output",
           "atomic_output", "write_text_atomic", "staged_directory"]

MAX_INPUT_BYTES: int = 16 * 1024 * 1024
"""Largest scenario or sweep file read (16 MiB). The shipped ones are a few hundred bytes; the
size is checked before reading, so a wrong path (a disk image, a log) fails at once."""

_BOMS = ((codecs.BOM_UTF32_LE, "UTF-32"), (codecs.BOM_UTF32_BE, "UTF-32"),
         (codecs.BOM_UTF16_LE, "UTF-16"), (codecs.BOM_UTF16_BE, "UTF-16"))


def _text(path: Path, raw: bytes, what: str) -> str:
    """``raw`` decoded as UTF-8 (a UTF-8 byte-order mark is dropped), or a ``ValueError``
    that names the file and, for UTF-16/32, the encoding it is in."""
    hint = "save it as UTF-8"
    for bom, name in _BOMS:  # UTF-32-LE starts with the UTF-16-LE mark: test it first
        if raw.startswith(bom):
            raise ValueError(f"{what} file {path} is not UTF-8 text: it is {name} (byte-order mark "
                             f"{bom.hex(' ')}); {hint}")
    if b"\x00" in raw[:4096]:
        guess = "UTF-32" if b"\x00\x00\x00" in raw[:16] else "UTF-16"
        raise ValueError(f"{what} file {path} is not UTF-8 text: it holds NUL bytes (is it {guess}?); {hint}")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{what} file {path} is not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset "
                         f"{exc.start}); {hint}") from None


def read_text(path: Path, what: str) -> str:
    """The UTF-8 text of a small input file, checked before it is read.

    Raises:
        FileNotFoundError: no such file.
        ValueError: a directory or a device, a file over :data:`MAX_INPUT_BYTES`, or text
            that is not UTF-8 (UTF-16/32 named as such); the message names the file.
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{what} file {path} is a directory, not a file")
    if not path.exists():
        raise FileNotFoundError(f"{what} file not found: {path}")
    if not path.is_file():
        raise ValueError(f"{what} file {path} is not a regular file (a device, pipe or socket)")
    size = path.stat().st_size
    if size > MAX_INPUT_BYTES:
        raise ValueError(f"{what} file {path} is {size} bytes; input files may hold at most {MAX_INPUT_BYTES}")
    return _text(path, path.read_bytes(), what)


def read_json_or_toml(path: Path, what: str) -> dict[str, Any]:
    """Parse a ``.json`` or ``.toml`` file holding one table/object.

    Args:
        path: The file.
        what: What the file is (``"scenario"``, ``"sweep"``), for error messages.

    Raises:
        FileNotFoundError: no such file.
        ValueError: another extension, a directory or a device, a file over
            :data:`MAX_INPUT_BYTES`, text that is not UTF-8 (UTF-16/32 named as such), text
            that does not parse (nesting too deep, integers with more digits than Python
            converts included).
        TypeError: the file parses to something other than one table/object.
    """
    path = Path(path)
    if path.suffix not in (".json", ".toml"):
        raise ValueError(f"{what} file must end in .json or .toml, got {path.name!r}")
    text = read_text(path, what)
    return parse_table(text, path, what, "toml" if path.suffix == ".toml" else "json")


def parse_table(text: str, path: Path, what: str, kind: str = "json") -> dict[str, Any]:
    """Parse ``text`` (``kind`` ``"json"`` or ``"toml"``) read from ``path`` into one table.

    Raises:
        ValueError: it does not parse (nesting too deep and integers with more digits than
            Python converts included); the message names the file.
        TypeError: it is not one table/object.
    """
    name = kind.upper()
    try:
        data = json.loads(text) if kind == "json" else tomllib.loads(text)
    except RecursionError:
        raise ValueError(f"{what} file {path} is not valid {name}: nested too deeply") from None
    except ValueError as exc:  # JSONDecodeError, TOMLDecodeError, integers beyond the digit limit
        raise ValueError(f"{what} file {path} is not valid {name}: {exc}") from exc
    if not isinstance(data, dict):
        raise TypeError(f"{what} file {path} must hold one table/object at the top level, got {type(data).__name__}")
    return data


def json_safe(value: object) -> object:
    """NaN/inf -> ``None``, recursively, so ``json.dumps(..., allow_nan=False)`` succeeds
    (NaN is not valid JSON)."""
    import math

    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value


# ---------------------------------------------------------------------------- output files
def check_output(path: str | Path, flag: str, overwrite: bool = False) -> Path:
    """Check an output path before any work is done: not a directory, and not an existing
    file unless ``overwrite``.

    Args:
        path: The file a command will write.
        flag: How the user named it (``"--json"``), for the message.
        overwrite: Whether an existing file may be replaced.

    Raises:
        ValueError: ``path`` is a directory, or its parent is a file.
        FileExistsError: ``path`` exists and ``overwrite`` is false (the message says to pass
            ``--overwrite``).
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{flag} {path} is a directory; give a file path")
    for parent in path.parents:
        if parent.exists() and not parent.is_dir():
            raise ValueError(f"{flag} {path}: {parent} is a file, not a directory")
    if path.exists() and not overwrite:
        raise FileExistsError(f"{flag} {path} already exists; pass --overwrite to replace it, or give another path")
    return path


@contextmanager
def atomic_output(path: str | Path, flag: str = "output", overwrite: bool = True) -> Iterator[Path]:
    """Write a file atomically: yields a temporary path in the same directory (same suffix, so
    writers that pick a format by extension still do), renamed over ``path`` when the block
    succeeds (:func:`replaced_atomically`) and removed when it raises. A reader never sees a
    half-written file, and an interrupted run leaves the old file as it was.

    Raises:
        ValueError / FileExistsError: as :func:`check_output` (checked again at the rename).
    """
    path = check_output(path, flag, overwrite)
    # another process may have written it meanwhile: checked again just before the rename
    with replaced_atomically(path, keep_suffix=True, before_replace=lambda: check_output(path, flag, overwrite)) as tmp:
        yield tmp


@contextmanager
def replaced_atomically(path: Path, *, keep_suffix: bool = False,
                        before_replace: Callable[[], Any] | None = None) -> Iterator[Path]:
    """The one atomic-replace mechanism: yields a temporary file in ``path``'s folder; when the
    block succeeds it gets the permissions of the file it replaces (or those of a newly created
    file: ``mkstemp`` alone would leave it readable by its owner only), is ``fsync``-ed, and
    renamed over ``path`` (``os.replace``, then the folder ``fsync``-ed); when the block or
    ``before_replace`` raises, ``path`` is untouched and the temporary file is removed.

    Args:
        path: The file to write.
        keep_suffix: Name the temporary file ``.<stem>.<random>.tmp<suffix>`` (writers that pick
            a format by extension still do); else ``.<name>.<random>.tmp``.
        before_replace: Called after the block, before the rename (a last check).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    mode = _file_mode(path)
    prefix, suffix = (f".{path.stem}.", f".tmp{path.suffix}") if keep_suffix else (f".{path.name}.", ".tmp")
    handle, name = tempfile.mkstemp(prefix=prefix, suffix=suffix, dir=path.parent)
    os.close(handle)
    tmp = Path(name)
    try:
        yield tmp
        if before_replace is not None:
            before_replace()
        os.chmod(tmp, mode)
        with tmp.open("rb+") as fh:
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    _fsync_dir(path.parent)


def _fsync_dir(folder: Path) -> None:
    # Makes the rename itself durable; not every platform can open a directory.
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _file_mode(path: Path) -> int:
    """The permission bits ``path`` keeps (if it exists) or a new file gets (``0o666 & ~umask``)."""
    try:
        return path.stat().st_mode & 0o777
    except FileNotFoundError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


def write_text_atomic(path: str | Path, text: str, flag: str = "output", overwrite: bool = True) -> Path:
    """Write ``text`` (UTF-8) to ``path`` through :func:`atomic_output`; returns ``path``."""
    with atomic_output(path, flag, overwrite) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


@contextmanager
def staged_directory(out_dir: str | Path, flag: str = "--out-dir", overwrite: bool = False) -> Iterator[Path]:
    """For commands that write several files into ``out_dir`` (reports): yields a fresh
    temporary directory inside ``out_dir`` (or its nearest existing parent); when the block
    succeeds, every file it holds is checked against ``out_dir`` (an existing file without
    ``overwrite`` refuses them all, before any is moved) and renamed into place with
    :func:`os.replace`. The temporary directory is always removed.

    Raises:
        ValueError: ``out_dir`` is a file.
        FileExistsError: a file the block wrote exists in ``out_dir`` and ``overwrite`` is false.
    """
    import shutil

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{flag} {out} is a file, not a directory")
    anchor = next(p for p in (out, *out.parents) if p.exists())  # out_dir is made only if the block succeeds
    stage = Path(tempfile.mkdtemp(prefix=".uas-sep-", dir=anchor))
    try:
        yield stage
        out.mkdir(parents=True, exist_ok=True)
        files = sorted(p for p in stage.rglob("*") if p.is_file())
        targets = [out / p.relative_to(stage) for p in files]
        taken = [str(t) for t in targets if t.exists()]
        if taken and not overwrite:
            raise FileExistsError(f"{flag} {out} already holds {', '.join(taken[:3])}"
                                  f"{' ...' if len(taken) > 3 else ''}; pass --overwrite to replace them, "
                                  "or give another directory")
        for source, target in zip(files, targets, strict=True):
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(source, target)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
