"""Every example runs, in its smoke mode where it has one (a subprocess each, as a user would)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

SMOKE = {
    "custom_stage.py": ["--smoke"],
    "fast_stage.py": ["--smoke"],
    "custom_scenario.py": ["--smoke"],
    "pettingzoo_loop.py": ["--smoke"],
    "sb3_ppo.py": ["--smoke"],
    "sb3_agent_ppo.py": ["--smoke"],
    "sb3_agent_dqn.py": ["--smoke"],
    "supersuit_ppo.py": ["--smoke"],
    "torchrl_mappo.py": ["--smoke"],
    "plot_encounter.py": [],
}
"""Examples run here; examples/benchmarl_mappo.py and examples/rllib_ppo.py run in their own venvs
(tests/adapters/test_benchmarl.py, tests/adapters/test_rllib.py)."""


def test_every_example_is_covered() -> None:
    present = {p.name for p in EXAMPLES.glob("*.py")}
    assert present - set(SMOKE) <= {"benchmarl_mappo.py", "rllib_ppo.py"}, present - set(SMOKE)


@pytest.mark.parametrize("name", sorted(SMOKE))
def test_example_runs(name: str, tmp_path: Path) -> None:
    args = list(SMOKE[name])
    if name == "supersuit_ppo.py":
        pytest.importorskip("supersuit")  # the test extra installs it; skip where it is absent
    if name in ("sb3_ppo.py", "sb3_agent_ppo.py", "sb3_agent_dqn.py", "supersuit_ppo.py"):
        args += ["--out", str(tmp_path / "ppo")]
    if name == "plot_encounter.py":
        args += ["--out", str(tmp_path / "encounter.png")]
    env = {**os.environ, "MPLBACKEND": "Agg", "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, str(EXAMPLES / name), *args], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-4000:]
    assert done.stdout.strip(), "an example says what it did"
