"""The README as a newcomer follows it: every Python block runs exactly as written (and those
of docs/environment.md), every command parses and runs from the venv, the set-up commands are
the ones CI runs, and every link of the README and docs/ leads somewhere."""

from __future__ import annotations

import re
import shlex
import unicodedata
from pathlib import Path

import pytest
import torch

import uas_sep_env  # noqa: F401

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
TEXT = README.read_text()
BLOCKS = re.findall(r"```python\n(.*?)```", TEXT, re.S)
BASH = re.findall(r"```bash\n(.*?)```", TEXT, re.S)


def test_readme_is_short_and_has_examples() -> None:
    assert len(TEXT.splitlines()) <= 250
    assert len(BLOCKS) >= 5


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_example_runs_as_written(index: int) -> None:
    previous = torch.get_num_threads()
    torch.set_num_threads(1)  # small examples on a shared CPU
    try:
        exec(compile(BLOCKS[index], f"README block {index}", "exec"), {})
    finally:
        torch.set_num_threads(previous)


def test_environment_doc_examples_run() -> None:
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "docs" / "environment.md").read_text(), re.S)
    assert blocks
    for index, code in enumerate(blocks):
        exec(compile(code, f"docs/environment.md block {index}", "exec"), {})


def _command_lines() -> list[str]:
    lines = []
    for block in BASH:
        for line in block.splitlines():
            line = line.split("#", 1)[0].strip()
            if line:
                lines.append(line)
    return lines


def _commands() -> list[list[str]]:
    out = []
    for line in _command_lines():
        for part in line.split("&&"):
            words = shlex.split(part.strip())
            if words and words[0] in ("uas-sep", ".venv/bin/uas-sep"):
                out.append(words[1:])
    return out


def test_readme_commands_parse() -> None:
    """Every ``uas-sep`` command the README shows is accepted by the current parser."""
    from uas_sep_env.apps.cli import build_parser

    commands = _commands()
    assert len(commands) >= 8
    parser = build_parser()
    for argv in commands:
        parser.parse_args(argv)


def test_every_command_runs_from_the_venv() -> None:
    """A new shell has no activated venv: each command part is ``.venv/bin/...`` or creates it."""
    for line in _command_lines():
        for part in line.split("&&"):
            part = part.strip()
            assert part.startswith((".venv/bin/", "python3 -m venv .venv")), part


def test_setup_commands_are_the_ones_ci_runs() -> None:
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    setup = [line for line in _command_lines() if line in ci]
    assert setup == [
        'python3 -m venv .venv && .venv/bin/pip install "torch==2.13.0" -e ".[plot,test]" && .venv/bin/uas-sep demo',
        ".venv/bin/python -m pytest",
    ]


def _slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading."""
    text = heading.strip().lower()
    text = "".join(c for c in text if c in " -_" or unicodedata.category(c)[0] in "LN")
    return text.replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)
    return {_slug(h) for h in re.findall(r"^#{1,6} (.+)$", text, re.M)}


DOCS = [README, *sorted((ROOT / "docs").glob("*.md"))]


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_links_lead_somewhere(doc: Path) -> None:
    """Every relative link names an existing file and, with ``#anchor``, an existing heading."""
    text = re.sub(r"```.*?```", "", doc.read_text(), flags=re.S)
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+://", target):
            continue
        file, _, anchor = target.partition("#")
        path = (doc.parent / file).resolve() if file else doc
        assert path.exists(), f"{doc.name}: link to missing {target}"
        if anchor and path.suffix == ".md":
            assert anchor in _anchors(path), f"{doc.name}: no heading #{anchor} in {path.name}"
