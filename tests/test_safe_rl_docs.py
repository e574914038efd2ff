"""docs/safe_rl.md: its Python example runs, and every ``uas-sep`` command it shows parses."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

DOC = Path(__file__).resolve().parents[1] / "docs" / "safe_rl.md"


def test_python_examples_run() -> None:
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S)
    assert blocks
    for index, code in enumerate(blocks):
        namespace: dict = {}
        exec(compile(code, f"docs/safe_rl.md block {index}", "exec"), namespace)
        if "ep_cost" in namespace:
            assert namespace["ep_cost"] >= 0.0


def test_commands_parse() -> None:
    from uas_sep_env.apps.cli import build_parser

    parser = build_parser()
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", DOC.read_text(), re.S):
        for line in block.replace("\\\n", " ").splitlines():
            words = shlex.split(line.split("#", 1)[0].strip())
            if words and words[0] == "uas-sep":
                commands.append(words[1:])
    assert any(c[0] == "train" and "--cost-limit" in c for c in commands)
    assert any(c[:2] == ["study", "saferl"] for c in commands)
    for argv in commands:
        parser.parse_args(argv)
