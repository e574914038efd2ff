"""Every Python example in the README runs against the current code."""

from __future__ import annotations

import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import uas_sep_env  # noqa: F401

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)


def test_readme_has_examples() -> None:
    assert len(BLOCKS) >= 3


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_example_runs(index: int) -> None:
    code = BLOCKS[index]
    # Keep the batched examples small in tests.
    code = re.sub(r"num_envs=\d{3,}", "num_envs=4", code)
    namespace: dict = {}
    if "observation, nominal_action" in code:  # the standalone-filter snippet needs inputs
        env = gym.make("UASSep-v0")
        obs, _ = env.reset(seed=0)
        for _ in range(300):
            obs, *_ = env.step(np.ones(65, dtype=np.int64))
        namespace.update(observation=obs["observation"], nominal_action=np.ones(65, dtype=np.int64))
    exec(compile(code, f"README block {index}", "exec"), namespace)


def _commands() -> list[list[str]]:
    import shlex

    out = []
    for block in re.findall(r"```bash\n(.*?)```", README.read_text(), re.S):
        for line in block.splitlines():
            line = line.split("#", 1)[0].strip()
            for part in line.split("&&"):
                words = shlex.split(part.strip())
                if words and words[0] in ("uas-sep", ".venv/bin/uas-sep"):
                    out.append(words[1:])
    return out


def test_readme_commands_parse() -> None:
    """Every ``uas-sep`` command the README shows is accepted by the current parser."""
    from uas_sep_env.cli import build_parser

    commands = _commands()
    assert len(commands) >= 8
    parser = build_parser()
    for argv in commands:
        parser.parse_args(argv)
