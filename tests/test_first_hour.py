"""What a first-time user (and an attacker) tries in the first hour: no file is replaced
unasked, a flag that would do nothing is an error naming what it needs, every mistake is one
line, and a plain function on ``UASSep-v0`` observations is a policy in every command."""

from __future__ import annotations

import json
import sys
import textwrap
from pathlib import Path

import pytest

from uas_sep_env.apps.cli import main
from uas_sep_env.files import atomic_output, check_output, staged_directory


@pytest.fixture
def scenario_file(tiny_scenario, tmp_path: Path) -> Path:  # type: ignore[no-untyped-def]
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps(tiny_scenario.to_dict()))
    return path


# ------------------------------------------------------------------ no silent overwrite
def test_existing_outputs_are_refused_before_anything_runs(cli_error, scenario_file: Path, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    base = ["--policy", "hold", "--episodes", "1", "--num-envs", "1", "--scenario", str(scenario_file)]
    for flag in ("--json", "--csv"):
        existing = tmp_path / f"old.{flag[2:]}"
        existing.write_text("keep me")
        line = cli_error(["evaluate", *base, flag, str(existing)], "evaluate")
        assert f"{flag} {existing} already exists; pass --overwrite" in line
        assert existing.read_text() == "keep me"
    old = tmp_path / "old.json"
    assert "already exists" in cli_error(["trace", *base, "--json", str(old)], "trace")
    assert "already exists" in cli_error(["benchmark", "hold", "--episodes", "1", "--scenario", str(scenario_file),
                                          "--json", str(old)], "benchmark")
    picture = tmp_path / "demo.png"
    picture.write_bytes(b"png")
    assert "--out" in cli_error(["demo", "--out", str(picture)], "demo")
    gif = tmp_path / "episode.gif"
    gif.write_bytes(b"gif")
    assert "--out" in cli_error(["render", "--policy", "hold", "--out", str(gif)], "render")
    assert old.read_text() == "keep me" and picture.read_bytes() == b"png" and gif.read_bytes() == b"gif"


def test_overwrite_replaces_and_leaves_no_temporary_file(scenario_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "summary.json"
    out.write_text("old")
    argv = ["evaluate", "--policy", "hold", "--episodes", "1", "--num-envs", "1", "--scenario", str(scenario_file),
            "--json", str(out), "--overwrite"]
    assert main(argv) == 0
    assert json.loads(out.read_text())["policy"] == "hold"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json", "tiny.json"]


def test_atomic_output_keeps_the_old_file_when_the_writer_fails(tmp_path: Path) -> None:
    path = tmp_path / "a.json"
    path.write_text("old")
    with pytest.raises(RuntimeError), atomic_output(path, "--json", overwrite=True) as tmp:
        assert tmp.parent == path.parent and tmp.suffix == ".json" and tmp != path
        tmp.write_text("half")
        raise RuntimeError("writer failed")
    assert path.read_text() == "old" and list(tmp_path.iterdir()) == [path]
    with pytest.raises(FileExistsError, match="--overwrite"), atomic_output(path, "--json", overwrite=False):
        pass
    with pytest.raises(ValueError, match="is a directory"):
        check_output(tmp_path, "--json")


def test_staged_directory_refuses_every_file_if_one_exists(tmp_path: Path) -> None:
    out = tmp_path / "figures"
    out.mkdir()
    (out / "b.md").write_text("old")
    with pytest.raises(FileExistsError, match="b.md"), staged_directory(out) as stage:
        (stage / "a.md").write_text("new")
        (stage / "b.md").write_text("new")
    assert sorted(p.name for p in out.iterdir()) == ["b.md"] and (out / "b.md").read_text() == "old"
    with staged_directory(out, overwrite=True) as stage:
        (stage / "a.md").write_text("new")
        (stage / "b.md").write_text("new")
    assert sorted(p.name for p in out.iterdir()) == ["a.md", "b.md"] and (out / "b.md").read_text() == "new"
    with pytest.raises(RuntimeError), staged_directory(tmp_path / "never") as stage:
        raise RuntimeError
    assert not (tmp_path / "never").exists()


# ------------------------------------------------------------------ flags without effect
@pytest.mark.parametrize(("flags", "fragment"), [
    (["--threat", "spoofing"], "--threat spoofing needs --degradation-r"),
    (["--r-max", "0.5"], "--r-max 0.5 needs --filter"),
    (["--alpha", "3"], "--alpha 3.0 needs --filter"),
    (["--solver", "exact"], "--solver exact needs --filter"),
    (["--gamma", "0.3"], "--gamma 0.3 needs --filter"),
    (["--filter", "observation", "--gamma", "0.3"], "--gamma has no effect with --filter observation"),
    (["--fallback", "predictive"], "--fallback predictive needs --filter"),
    (["--filter", "action", "--fallback", "nominal"], "--fallback has no effect with --filter action"),
    (["--filter", "predictive", "--fallback", "predictive"], "fallback"),
    (["--degradation-model", "probabilistic", "--degradation-r", "0.5"], "--degradation-model was renamed --threat"),
    (["--filter", "CBF"], "unknown filter 'CBF'; choose one of none, observation, action"),
    (["--filter", "cbf"], "'cbf' is now called 'action'"),
    (["--filter", "adversarial"], "'adversarial' is a threat model"),
    (["--filter", "observation,action"], "filters are joined with '+', e.g. 'observation+action'"),
    (["--filter", "observation action"], "filters are joined with '+'"),
])
def test_threat_and_filter_mistakes(cli_error, scenario_file: Path, flags: list[str], fragment: str) -> None:  # type: ignore[no-untyped-def]
    for command in ("evaluate", "trace"):
        line = cli_error([command, "--policy", "hold", "--episodes", "1", "--scenario", str(scenario_file), *flags],
                         command)
        assert fragment in line
        if "unknown filter" in fragment:
            assert "adversarial" not in line  # the filters are listed, not the threat models


def test_other_flags_without_effect(cli_error, scenario_file: Path, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    base = ["--policy", "hold", "--episodes", "1", "--scenario", str(scenario_file)]
    assert "--windows adds" in cli_error(["trace", *base, "--windows"], "trace")
    assert "no effect with --no-replay" in cli_error(["trace", *base, "--no-replay", "--replay-s", "10"], "trace")
    assert "has no effect with --policy hold" in cli_error(
        ["evaluate", *base, "--checkpoint", str(tmp_path / "x.pt")], "evaluate")
    assert "give one" in cli_error(["benchmark", "hold", "--quick", "--episodes", "2"], "benchmark")
    assert "--sample would have no effect" in cli_error(
        ["benchmark", "ppo", "--from-sweep", str(tmp_path / "r.jsonl"), "--sample"], "benchmark")
    assert "POLICY would have no effect" in cli_error(["benchmark", "hold", "--table", str(tmp_path / "a.json")],
                                                     "benchmark")
    assert "needs --window-m" in cli_error(["render", "--policy", "hold", "--center", "0,0",
                                            "--out", str(tmp_path / "e.gif")], "render")


def test_render_names_the_writer_an_mp4_needs(cli_error, tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    import shutil

    monkeypatch.setattr(shutil, "which", lambda name: None)
    line = cli_error(["render", "--policy", "hold", "--out", str(tmp_path / "x.mp4")], "render")
    assert "ffmpeg" in line and "x.gif" in line
    assert "x.gif" in cli_error(["render", "--policy", "hold", "--out", str(tmp_path / "x.avi")], "render")


def test_sweep_lists_the_named_sweeps(cli_error) -> None:  # type: ignore[no-untyped-def]
    line = cli_error(["sweep", "quik"], "sweep")
    assert "unknown sweep 'quik' (did you mean 'quick'?)" in line and "paper, quick" in line
    assert "needs --backend ray" in cli_error(["sweep", "quick", "--address", "10.0.0.1:6379"], "sweep")


# ------------------------------------------------------------------ module:attribute policies
_POLICIES = '''
import numpy as np

calls = {"sample": [], "seed": []}

def policy(obs):
    assert set(obs) == {"observation", "active"} and obs["observation"].ndim == 2
    return np.ones(obs["active"].shape, np.int64)

def sampling(obs, sample=False, seed=None):
    calls["sample"].append(sample)
    calls["seed"].append(seed)
    return np.ones(obs["active"].shape, np.int64)

def make(seed, sample):
    calls["factory"] = (seed, sample)
    return policy

def wrong(obs):
    return np.full(obs["active"].shape, 7)
'''


@pytest.fixture
def policy_module(tmp_path: Path, monkeypatch):  # type: ignore[no-untyped-def]
    name = f"first_hour_policies_{tmp_path.name}"
    (tmp_path / f"{name}.py").write_text(textwrap.dedent(_POLICIES))
    monkeypatch.syspath_prepend(str(tmp_path))
    yield name
    sys.modules.pop(name, None)


def test_a_plain_function_is_a_policy_in_every_command(policy_module: str, scenario_file: Path, tmp_path: Path,
                                                       capsys) -> None:  # type: ignore[no-untyped-def]
    import importlib

    spec = f"{policy_module}:policy"
    assert main(["evaluate", "--policy", spec, "--episodes", "2", "--num-envs", "2",
                 "--scenario", str(scenario_file)]) == 0
    held = capsys.readouterr().out
    assert main(["evaluate", "--policy", "hold", "--episodes", "2", "--num-envs", "2",
                 "--scenario", str(scenario_file)]) == 0
    hold = capsys.readouterr().out
    assert held.splitlines()[2:] == hold.splitlines()[2:]  # ones = hold: the same episodes
    assert main(["trace", "--policy", spec, "--episodes", "1", "--scenario", str(scenario_file), "--no-replay"]) == 0
    assert main(["benchmark", spec, "--episodes", "1", "--scenario", str(scenario_file),
                 "--json", str(tmp_path / "b.json")]) == 0
    module = importlib.import_module(policy_module)
    assert main(["evaluate", "--policy", f"{policy_module}:sampling", "--sample", "--seed", "7", "--episodes", "1",
                 "--scenario", str(scenario_file)]) == 0
    assert set(module.calls["sample"]) == {True} and set(module.calls["seed"]) == {7}
    assert main(["evaluate", "--policy", f"{policy_module}:make", "--seed", "3", "--episodes", "1",
                 "--scenario", str(scenario_file)]) == 0
    assert module.calls["factory"] == (3, False)


def test_a_function_returning_bad_codes_is_one_line(cli_error, policy_module: str, scenario_file: Path) -> None:  # type: ignore[no-untyped-def]
    line = cli_error(["evaluate", "--policy", f"{policy_module}:wrong", "--episodes", "1",
                      "--scenario", str(scenario_file)], "evaluate")
    assert "codes outside {0, 1, 2}" in line


def test_atomic_outputs_get_the_permissions_of_a_new_file_and_keep_a_replaced_ones(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """One replace mechanism (files.replaced_atomically) for CLI outputs and training run files:
    a written file is readable as any new file is (not mkstemp's owner-only 0600), and an
    overwritten one keeps its bits."""
    import os

    from uas_sep_env.apps.training.run_files import atomic_write_text
    from uas_sep_env.files import write_text_atomic

    umask = os.umask(0o022)
    try:
        fresh = write_text_atomic(tmp_path / "out.json", "{}")
        assert fresh.stat().st_mode & 0o777 == 0o644
        kept = tmp_path / "kept.json"
        kept.write_text("old")
        kept.chmod(0o640)
        write_text_atomic(kept, "new")
        atomic_write_text(kept, "newer")
        assert kept.read_text() == "newer" and kept.stat().st_mode & 0o777 == 0o640
    finally:
        os.umask(umask)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kept.json", "out.json"]  # no temporary left


def test_the_fallback_flag_reaches_the_filter_and_leaves_each_filter_its_own_default() -> None:
    from uas_sep_env.apps.cli import build_parser
    from uas_sep_env.apps.evaluation.stack_flags import stack_from_args

    parser = build_parser()

    def params(*flags: str) -> dict:
        return stack_from_args(parser.parse_args(["evaluate", "--policy", "hold", *flags])).filter_params

    assert params("--filter", "certified", "--fallback", "predictive") == {"fallback": "predictive"}
    assert "fallback" not in params("--filter", "certified")  # the certified filter's own default: nominal
    assert "fallback" not in params("--filter", "predictive")  # the predictive filter's own: least_violating
    assert params("--filter", "predictive", "--fallback", "nominal")["fallback"] == "nominal"
