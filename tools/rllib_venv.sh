#!/usr/bin/env bash
# Create (or bring up to date) .venv-rllib: Ray RLlib beside this package.
#
# ray[rllib] 2.61 pins gymnasium==1.2.2 while the package's main environment (.venv) runs the
# newest gymnasium its range allows (<1.5), so RLlib gets its own virtual environment (as
# BenchMARL does, tools/benchmarl_venv.sh). Idempotent: a second run only checks the pins.
# Usage, from anywhere:  bash tools/rllib_venv.sh
#
# Recipe (docs/ecosystem.md, "RLlib"):
#   * torch first, the local CPU build (a torch from PyPI would be a multi-GB CUDA build);
#   * this package editable with its `rllib` extra: ray[rllib] at the version the recipe was
#     measured with, which brings gymnasium 1.2.2 (inside this package's gymnasium>=1.1,<1.5),
#     and PettingZoo; the package's other pins are met beside them.
set -euo pipefail
cd "$(dirname "$0")/.."

VENV="${RLLIB_VENV:-.venv-rllib}"
PYTHON="${PYTHON:-python3}"
export PIP_DISABLE_PIP_VERSION_CHECK=1

if [ ! -x "$VENV/bin/python" ]; then
  "$PYTHON" -m venv "$VENV"
fi
PIP=("$VENV/bin/python" -m pip install -q)
"${PIP[@]}" "torch==2.13.0"
"${PIP[@]}" -e ".[rllib]" "pytest>=7"

"$VENV/bin/python" - <<'PY'
import importlib.metadata as md

import ray.rllib  # noqa: F401
from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv  # noqa: F401

from uas_sep_env.adapters.pettingzoo import parallel_env  # noqa: F401

versions = {n: md.version(n) for n in ("ray", "gymnasium", "pettingzoo", "torch")}
assert versions["ray"] == "2.61.0" and versions["gymnasium"] == "1.2.2", versions
print("rllib venv ready:", ", ".join(f"{k} {v}" for k, v in versions.items()))
PY
