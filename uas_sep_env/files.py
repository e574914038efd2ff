"""Reading the package's small structured input files (scenarios, sweep definitions)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import tomllib

__all__ = ["read_json_or_toml"]


def read_json_or_toml(path: Path, what: str) -> Any:
    """Parse a ``.json`` or ``.toml`` file.

    Args:
        path: The file.
        what: What the file is (``"scenario"``, ``"sweep"``), for error messages.

    Raises:
        ValueError: another extension, or the text does not parse.
        FileNotFoundError: no such file.
    """
    if path.suffix not in (".json", ".toml"):
        raise ValueError(f"{what} file must end in .json or .toml, got {path.name!r}")
    if not path.is_file():
        raise FileNotFoundError(f"{what} file not found: {path}")
    text = path.read_text()
    try:
        return json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"{what} file {path} is not valid {path.suffix[1:].upper()}: {exc}") from exc
