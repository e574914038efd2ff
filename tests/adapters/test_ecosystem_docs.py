"""The code of docs/ecosystem.md's PettingZoo, Stable-Baselines3 and SuperSuit sections runs (each
section's ```python blocks in order, in one namespace)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch

DOC = Path(__file__).resolve().parents[2] / "docs" / "ecosystem.md"
SKIP = "# full episodes: not run by the docs test"  # runs in test_sb3.py on a short scenario


def section_blocks(title: str) -> list[str]:
    text = DOC.read_text()
    start = text.index(f"\n## {title}\n")
    end = text.find("\n## ", start + 1)
    section = text[start:] if end < 0 else text[start:end]
    return re.findall(r"```python\n(.*?)```", section, re.S)


@pytest.mark.parametrize("title", ["PettingZoo", "Stable-Baselines3", "Per-aircraft SB3", "SuperSuit"])
def test_section_code_runs(title: str) -> None:
    if title == "SuperSuit":
        pytest.importorskip("supersuit")
    blocks = section_blocks(title)
    assert len(blocks) >= (1 if title == "SuperSuit" else 2)
    previous = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny policies on a shared CPU (see the throughput note)
    try:
        namespace: dict = {}
        for index, code in enumerate(blocks):
            if not code.startswith(SKIP):
                exec(compile(code, f"docs/ecosystem.md {title} block {index}", "exec"), namespace)
    finally:
        torch.set_num_threads(previous)
