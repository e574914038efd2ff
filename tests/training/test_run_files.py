"""No silent data loss (issue 13): an out-dir holding a run is refused unless --overwrite or
--resume; resume appends to metrics.csv and keeps the best score; checkpoint and run.json
writes are atomic."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import pytest
import torch
from uas_sep_env.baselines.ppo import load_checkpoint

import uas_sep_env.apps.training.ppo as ppo_module
from uas_sep_env.apps.cli import main
from uas_sep_env.apps.training import OutDirNotEmptyError, TrainConfig, train
from uas_sep_env.apps.training.run_files import atomic_write, atomic_write_text, prepare_out_dir


def _config(out: Path, **overrides) -> TrainConfig:  # type: ignore[no-untyped-def]
    values = dict(num_envs=2, rollout_steps=8, iterations=4, eval_every=2, eval_episodes=1,
                  confirm_candidates=0, final_eval_episodes=0, minibatch_size=32, embed_dim=8,
                  num_heads=2, out_dir=str(out), progress=False)
    values.update(overrides)
    return TrainConfig(**values)


def _rows(out: Path) -> list[dict[str, str]]:
    return list(csv.DictReader((out / "metrics.csv").open()))


def test_existing_run_is_refused_and_left_intact(tiny_scenario, tmp_path) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "run"
    train(_config(out), scenario=tiny_scenario, eval_scenario=tiny_scenario)
    before = {name: (out / name).read_bytes() for name in ("best.pt", "last.pt", "metrics.csv", "run.json")}
    with pytest.raises(OutDirNotEmptyError, match="--overwrite.*--resume"):
        train(_config(out, seed=1), scenario=tiny_scenario, eval_scenario=tiny_scenario)
    assert {name: (out / name).read_bytes() for name in before} == before


def test_cli_refuses_an_existing_run(tiny_scenario, tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "run"
    out.mkdir()
    (out / "best.pt").write_bytes(b"precious")
    assert issubclass(OutDirNotEmptyError, OSError)  # so the CLI reports it in one line, status 2
    assert main(["train", "--iterations", "1", "--out-dir", str(out)]) == 2
    err = capsys.readouterr().err
    assert "best.pt" in err and "--overwrite" in err and len(err.strip().splitlines()) == 1
    assert (out / "best.pt").read_bytes() == b"precious"
    # argparse: --overwrite and --resume exclude each other
    assert main(["train", "--overwrite", "--resume", "--out-dir", str(out)]) == 2
    assert "not allowed with" in capsys.readouterr().err


def test_overwrite_starts_fresh(tiny_scenario, tmp_path) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "run"
    train(_config(out, iterations=4), scenario=tiny_scenario, eval_scenario=tiny_scenario)
    (out / "notes.txt").write_text("mine")
    train(_config(out, iterations=2), scenario=tiny_scenario, eval_scenario=tiny_scenario, overwrite=True)
    assert [int(r["iteration"]) for r in _rows(out)] == [1, 2]
    assert (out / "notes.txt").read_text() == "mine"  # only run outputs are deleted


def test_resume_appends_and_keeps_the_best_score(tiny_scenario, tmp_path) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "run"
    train(_config(out, iterations=4), scenario=tiny_scenario, eval_scenario=tiny_scenario)
    first_rows = _rows(out)
    first = json.loads((out / "run.json").read_text())
    with pytest.raises(ValueError, match="learning_rate"):
        train(_config(out, iterations=8, learning_rate=1e-3), scenario=tiny_scenario,
              eval_scenario=tiny_scenario, resume=True)
    result = train(_config(out, iterations=8), scenario=tiny_scenario, eval_scenario=tiny_scenario, resume=True)
    rows = _rows(out)
    assert [int(r["iteration"]) for r in rows] == list(range(1, 9))
    assert rows[:4] == first_rows  # the earlier rows are kept as they were
    assert int(rows[-1]["frames"]) == 8 * 2 * 8 and result.iterations == 8
    run = json.loads((out / "run.json").read_text())
    assert run["resumed_from_iteration"] == 4 and run["iterations"] == 8
    assert run["best_score"] <= first["best_score"]
    assert load_checkpoint(out / "last.pt")[2]["iteration"] == 8


def test_resume_drops_rows_written_after_the_last_checkpoint(tiny_scenario, tmp_path) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "run"
    train(_config(out, iterations=3), scenario=tiny_scenario, eval_scenario=tiny_scenario)
    # A run killed after writing row 4 but before its checkpoint: last.pt says iteration 3.
    assert load_checkpoint(out / "last.pt")[2]["iteration"] == 3
    rows = _rows(out)
    with (out / "metrics.csv").open("a", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writerow({**rows[-1], "iteration": "4", "frames": "-1"})
    train(_config(out, iterations=5), scenario=tiny_scenario, eval_scenario=tiny_scenario, resume=True)
    rows = _rows(out)
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3, 4, 5]
    assert int(rows[3]["frames"]) == 4 * 2 * 8  # the orphan row was replaced by the resumed one


def test_resume_without_a_run_and_both_flags_are_errors(tmp_path) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(FileNotFoundError, match="last.pt"):
        prepare_out_dir(tmp_path / "empty", resume=True)
    with pytest.raises(ValueError, match="exclude each other"):
        prepare_out_dir(tmp_path, overwrite=True, resume=True)
    assert prepare_out_dir(tmp_path / "new") is False and (tmp_path / "new").is_dir()


def test_atomic_write_keeps_the_old_file_when_writing_fails(tmp_path) -> None:  # type: ignore[no-untyped-def]
    target = tmp_path / "run.json"
    atomic_write_text(target, "old")

    def half_then_crash(tmp: Path) -> None:
        tmp.write_text("ne")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic_write(target, half_then_crash)
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.json"]  # no temporary left


def test_atomic_write_gives_ordinary_permissions(tmp_path) -> None:  # type: ignore[no-untyped-def]
    umask = os.umask(0o022)
    try:
        fresh = atomic_write_text(tmp_path / "new.json", "{}")
        assert fresh.stat().st_mode & 0o777 == 0o644  # not mkstemp's 0o600
        kept = tmp_path / "kept.json"
        kept.write_text("{}")
        kept.chmod(0o640)
        atomic_write_text(kept, "[]")
        assert kept.stat().st_mode & 0o777 == 0o640
    finally:
        os.umask(umask)


def test_trainer_checkpoint_writes_are_atomic(tiny_scenario, tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """A crash in the middle of writing a checkpoint leaves the previous best.pt / last.pt
    loadable (before the fix, save_checkpoint wrote straight into them)."""
    out = tmp_path / "run"
    real_save = ppo_module.save_checkpoint
    calls = {"n": 0}

    def crashing_save(path, *args, **kwargs):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        if calls["n"] <= 2:  # the first screen's best.pt and last.pt
            return real_save(path, *args, **kwargs)
        Path(path).write_bytes(b"truncated checkpo")
        raise KeyboardInterrupt("killed while writing")

    monkeypatch.setattr(ppo_module, "save_checkpoint", crashing_save)
    with pytest.raises(KeyboardInterrupt):
        train(_config(out), scenario=tiny_scenario, eval_scenario=tiny_scenario)
    for name in ("best.pt", "last.pt"):
        assert load_checkpoint(out / name)[2]["iteration"] == 2
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]


def test_run_json_write_is_atomic(tiny_scenario, tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    replaced: list[str] = []
    real_replace = os.replace

    def spy(src, dst):  # type: ignore[no-untyped-def]
        replaced.append(Path(dst).name)
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", spy)
    train(_config(tmp_path / "run", iterations=2), scenario=tiny_scenario, eval_scenario=tiny_scenario)
    assert {"run.json", "best.pt", "last.pt", "trainer_state.pt"} <= set(replaced)


def test_a_run_saved_before_the_schedule_fields_resumes(tiny_scenario, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """``last.pt`` of a release without ``lr_end_fraction``, ``fast_tanh``,
    ``eval_start_iteration`` and the proximity-ramp fields resumes under their defaults, and
    only under them."""
    out = tmp_path / "run"
    train(_config(out, iterations=2), scenario=tiny_scenario, eval_scenario=tiny_scenario)
    payload = torch.load(out / "last.pt", weights_only=True)
    for key in ("lr_end_fraction", "fast_tanh", "eval_start_iteration", "conflict_penalty", "conflict_radius_m"):
        del payload["extra"]["config"][key]
    torch.save(payload, out / "last.pt")
    with pytest.raises(ValueError, match="fast_tanh"):
        train(_config(out, iterations=3, fast_tanh=True), scenario=tiny_scenario, eval_scenario=tiny_scenario,
              resume=True)
    with pytest.raises(ValueError, match="conflict_penalty"):
        train(_config(out, iterations=3, conflict_penalty=1.0), scenario=tiny_scenario, eval_scenario=tiny_scenario,
              resume=True)
    result = train(_config(out, iterations=3), scenario=tiny_scenario, eval_scenario=tiny_scenario, resume=True)
    assert result.iterations == 3 and [int(r["iteration"]) for r in _rows(out)] == [1, 2, 3]
