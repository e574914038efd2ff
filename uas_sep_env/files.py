"""Reading the package's small structured input files (scenarios, sweep definitions)."""

from __future__ import annotations

import codecs
import json
from pathlib import Path
from typing import Any

import tomllib

__all__ = ["json_safe", "read_json_or_toml", "read_text", "parse_table", "MAX_INPUT_BYTES"]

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
