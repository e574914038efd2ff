"""No loader of the package runs code from a data file: a pickle that would create a marker
file when unpickled is refused by every loader (checkpoints, BenchMARL exports, scenarios,
sweep and config files, results) with one line and exit status 2, and the marker never
appears. (SB3 ``.zip`` models: tests/adapters/test_sb3*.py.)"""

from __future__ import annotations

import gzip
import os
import pickle
from pathlib import Path

import pytest
import torch


class _Payload:
    """Unpickling this runs ``os.system`` (what an attacker would put in a data file)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (os.system, (f"touch {self.marker}",))


@pytest.fixture
def marker(tmp_path: Path) -> Path:
    return tmp_path / "code-ran"


def _torch_pickle(path: Path, marker: Path) -> Path:
    torch.save({"kind": "benchmarl-shared-mlp-actor", "format": 1, "state_dict": _Payload(marker)}, path)
    return path


def _plain_pickle(path: Path, marker: Path, compress: bool = False) -> Path:
    data = pickle.dumps(_Payload(marker))
    path.write_bytes(gzip.compress(data) if compress else data)
    return path


def test_the_payload_would_run_if_unpickled(tmp_path: Path, marker: Path) -> None:
    pickle.loads(_plain_pickle(tmp_path / "x.pkl", marker).read_bytes())  # noqa: S301 - the control
    assert marker.exists()


def test_every_loader_refuses_a_pickle(cli_error, tmp_path: Path, marker: Path) -> None:  # type: ignore[no-untyped-def]
    checkpoint = _torch_pickle(tmp_path / "evil.pt", marker)
    lines = [
        cli_error(["evaluate", "--checkpoint", str(checkpoint)], "evaluate"),
        cli_error(["evaluate", "--policy", str(checkpoint)], "evaluate"),
        cli_error(["evaluate", "--policy", "benchmarl", "--checkpoint", str(checkpoint)], "evaluate"),
        cli_error(["benchmark", str(checkpoint), "--episodes", "1", "--json", str(tmp_path / "b.json")], "benchmark"),
        cli_error(["evaluate", "--policy", "hold", "--scenario",
                   str(_plain_pickle(tmp_path / "evil.toml", marker))], "evaluate"),
        cli_error(["evaluate", "--policy", "hold", "--scenario",
                   str(_plain_pickle(tmp_path / "evil.json", marker))], "evaluate"),
        cli_error(["sweep", str(_plain_pickle(tmp_path / "sweep.toml", marker))], "sweep"),
        cli_error(["train", "--config", str(_plain_pickle(tmp_path / "config.json", marker))], "train"),
        cli_error(["report", str(_plain_pickle(tmp_path / "results.jsonl", marker)),
                   "--out-dir", str(tmp_path / "figures")], "report"),
        cli_error(["report", str(_plain_pickle(tmp_path / "results.jsonl.gz", marker, compress=True)),
                   "--out-dir", str(tmp_path / "figures")], "report"),
        cli_error(["benchmark", "ppo", "--from-sweep", str(_plain_pickle(tmp_path / "sweep.jsonl", marker)),
                   "--json", str(tmp_path / "c.json")], "benchmark"),
    ]
    assert not marker.exists(), "a loader unpickled the payload"
    assert all("Traceback" not in line for line in lines)


def test_library_loaders_use_weights_only(tmp_path: Path, marker: Path) -> None:
    from uas_sep_env.baselines.ppo import CheckpointError, PPOPolicy

    from uas_sep_env.adapters.benchmarl import BenchMARLPolicy, ExportError

    checkpoint = _torch_pickle(tmp_path / "evil.pt", marker)
    with pytest.raises(CheckpointError):
        PPOPolicy.load(checkpoint)
    with pytest.raises(ExportError):
        BenchMARLPolicy.load(checkpoint)
    assert not marker.exists()
