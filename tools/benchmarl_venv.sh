#!/usr/bin/env bash
# Create (or bring up to date) .venv-benchmarl: BenchMARL 1.5 beside this package.
#
# BenchMARL 1.5.2 pins torchrl>=0.10,<0.12 while the package's main environment (.venv) runs
# torchrl 0.15, so BenchMARL gets its own virtual environment. Idempotent: a second run only
# checks the pins. Usage, from anywhere:  bash tools/benchmarl_venv.sh
#
# Recipe (docs/benchmarl.md):
#   * torch first, the local CPU build (a torch from PyPI would be a multi-GB CUDA build);
#   * torchrl 0.11.1 / tensordict 0.11.0, the newest pair BenchMARL 1.5.2 accepts;
#   * BenchMARL with --no-deps, then its runtime dependencies by hand: BenchMARL lists
#     torchvision and av<14, but imports neither on the paths used here (no rendering, no
#     video logging), and PyPI's torchvision does not import beside the CPU torch build
#     ("operator torchvision::nms does not exist"), so both are left out;
#   * this package editable with --no-deps (its torchrl>=0.8 pin is met by 0.11.1), plus
#     the few packages it needs.
set -euo pipefail
cd "$(dirname "$0")/.."

VENV="${BENCHMARL_VENV:-.venv-benchmarl}"
PYTHON="${PYTHON:-python3}"
export PIP_DISABLE_PIP_VERSION_CHECK=1

PINS=(
  "torchrl==0.11.1"
  "tensordict==0.11.0"
  "hydra-core==1.3.8"
  "omegaconf==2.3.1"
  "pyyaml>=6"
  "tqdm>=4.60"
  "gymnasium>=1.1"
  "numpy>=1.24"
  "numba>=0.60"
  "pytest>=7"
)

if [ ! -x "$VENV/bin/python" ]; then
  "$PYTHON" -m venv "$VENV"
fi
PIP=("$VENV/bin/python" -m pip install -q)
"${PIP[@]}" "torch==2.13.0"
"${PIP[@]}" "${PINS[@]}"
"${PIP[@]}" --no-deps "benchmarl==1.5.2"
"${PIP[@]}" --no-deps -e .

"$VENV/bin/python" - <<'PY'
import importlib.metadata as md
import sys

import benchmarl  # noqa: F401
import torchrl  # noqa: F401

from uas_sep_env.adapters.benchmarl import UASSepTask  # noqa: F401

versions = {n: md.version(n) for n in ("benchmarl", "torchrl", "tensordict", "torch")}
assert versions["benchmarl"] == "1.5.2" and versions["torchrl"] == "0.11.1", versions
assert "torchvision" not in sys.modules
print("benchmarl venv ready:", ", ".join(f"{k} {v}" for k, v in versions.items()))
PY
