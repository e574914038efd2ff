"""Sweep definitions: presets, grid expansion, validation before anything runs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from uas_sep_env.apps.experiments import (
    FilterGrid,
    RunConfig,
    SweepDefinition,
    load_sweep,
    preset_path,
    sweep_from_dict,
)

PAPER_R = tuple(round(0.05 * i, 10) for i in range(21))


def test_paper_preset_is_the_papers_grid() -> None:
    sweep = load_sweep("paper")
    assert sweep.R == PAPER_R
    assert sweep.episodes == 100 and sweep.gamma == 0.2 and sweep.solver == "paper"
    assert sweep.filters == ("none", "observation", "action")
    assert sweep.degradation.model == "deterministic" and sweep.degradation.adversary == "hide_danger"
    assert sweep.policy.kind == "ppo" and sweep.policy.checkpoint is None and sweep.policy.deterministic
    params = sweep.filter_parameters()
    assert set(params) == {(r, 5.0) for r in (0.1, 0.4, 0.5, 0.7, 1.0)} | {(0.7, a) for a in (1.0, 10.0, 20.0)}
    configs = sweep.configurations()
    assert len(configs) == 21 + 2 * 21 * 8 == 357
    assert sweep.total_episodes == 35_700
    assert len({c.key for c in configs}) == 357
    by_filter = {f: sum(c.filter == f for c in configs) for f in sweep.filters}
    assert by_filter == {"none": 21, "observation": 168, "action": 168}
    assert all(c.gamma == 0.2 for c in configs if c.filter == "action")
    assert all(c.gamma is None for c in configs if c.filter != "action")


def test_quick_preset_and_range_syntax() -> None:
    sweep = load_sweep("quick")
    assert sweep.R == (0.0, 0.25, 0.5, 0.75, 1.0)
    assert sweep.episodes < 10
    assert preset_path("quick").is_file()


def test_json_file_and_relative_paths(tmp_path: Path) -> None:
    data = {"name": "j", "R": [0.0, 0.5], "filters": ["none"], "env": {"scenario": "s.toml"},
            "policy": {"kind": "hold"}}
    (tmp_path / "s.json").write_text(json.dumps(data))
    sweep = load_sweep(tmp_path / "s.json")
    assert sweep.env.scenario == str((tmp_path / "s.toml").resolve())
    assert [c.key for c in sweep.configurations()] == ["none R=0", "none R=0.5"]
    assert sweep_from_dict(sweep.to_dict()) == sweep


@pytest.mark.parametrize(
    ("text", "error", "match"),
    [
        ('name = "x"\nR = [0.1]\nbogus = 1', TypeError, r"unknown keys \['bogus'\]"),
        ('name = "x"\nR = [0.1]\n[policy]\nchekpoint = "a"', TypeError, r"\[policy\].*unknown keys"),
        ('name = "x"\nR = [0.1]\n[[filter_grid]]\nR_max = [0.1]\nalpha = [1.0]', TypeError, "filter_grid"),
        ('name = "x"\nR = [0.1]\n[env]\nsensing = 3', TypeError, r"\[env\]"),
        ('name = "x"\nR = [0.1, 1.5]', ValueError, r"R\[1\] must be in \[0, 1\], got 1.5"),
        ('name = "x"\nR = [0.1, 0.1]', ValueError, "twice"),
        ('name = "x"\nR = [0.1]\nepisodes = 0', ValueError, "episodes must be >= 1"),
        ('name = "x"\nR = [0.1]\ngamma = 1.0', ValueError, "gamma"),
        ('name = "x"\nR = [0.1]\n[[filter_grid]]\nR_max = [-0.1]', ValueError, "R_max"),
        ('name = "x"\nR = [0.1]\n[[filter_grid]]\nR_max = [0.5]\nalpha_s = [0.0]', ValueError, "alpha_s"),
        ('name = "x"\nR = [0.1]\nfilters = ["none", "cbf"]', ValueError, "unknown filters"),
        ('name = "x"\nR = [0.1]\nfilters = ["observation"]', ValueError, "filter_grid"),
        ('name = "x"\nR = [0.1]\n[policy]\nkind = "dqn"', ValueError, "policy.kind"),
        ('name = "x"\nR = [0.1]\n[policy]\ntanh = "approx"', ValueError, "policy.tanh"),
        ('name = "x"\nR = [0.1]\n[policy]\nkind = "hold"\ntanh = "fast"', ValueError, "policy.tanh is for the PPO"),
        ('name = "x"\nR = [0.1]\nsolver = "fast"', ValueError, "solver"),
        ('name = "x"\nR = [0.1]\n[degradation]\nmodel = "gauss"', ValueError, "degradation.model"),
        ('name = "x"\nR = {start = 0.0, stop = 1.0}', ValueError, "start, stop and step"),
        ('name = "x"', ValueError, "missing required key 'R'"),
        ('name = "x"\nR = [0.1', ValueError, "not valid TOML"),
    ],
)
def test_bad_files_fail_clearly(tmp_path: Path, text: str, error: type[Exception], match: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(error, match=match) as info:
        load_sweep(path)
    assert str(path) in str(info.value)


def test_missing_file_and_bad_suffix(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        load_sweep(tmp_path / "nope.toml")
    with pytest.raises(ValueError, match=r"\.json or \.toml"):
        load_sweep(tmp_path / "sweep.yaml")


def test_run_config_validation_and_keys() -> None:
    assert RunConfig("action", 0.35, 0.7, 5, 0.2).key == "action R=0.35 R_max=0.7 alpha=5 gamma=0.2"
    assert RunConfig("none", 0.1 + 0.2).R == 0.3  # grid values are rounded, keys exact
    with pytest.raises(ValueError, match="takes no"):
        RunConfig("none", 0.1, R_max=0.5)
    with pytest.raises(ValueError, match="needs gamma"):
        RunConfig("action", 0.1, 0.5, 5.0)
    with pytest.raises(ValueError, match="only the action filter"):
        RunConfig("observation", 0.1, 0.5, 5.0, 0.2)


def test_grid_union_counts_duplicates_once() -> None:
    sweep = SweepDefinition(name="u", R=(0.0,), filters=("observation",),
                            filter_grid=(FilterGrid((0.4, 0.7), (5.0,)), FilterGrid((0.7,), (1.0, 5.0))))
    assert sweep.filter_parameters() == ((0.4, 5.0), (0.7, 5.0), (0.7, 1.0))


def test_fingerprint_tracks_the_definition_not_paths() -> None:
    sweep = load_sweep("quick")
    assert sweep.fingerprint() == load_sweep("quick").fingerprint()
    assert sweep.with_overrides(episodes=5).fingerprint() != sweep.fingerprint()
    assert sweep.with_overrides(gamma=0.3).fingerprint() != sweep.fingerprint()
    moved = sweep.with_overrides(env={"scenario": "/elsewhere/s.toml", "sensing_range_m": 750.0,
                                      "num_intruders": 8})
    assert moved.fingerprint() == sweep.fingerprint()  # contents are fingerprinted via extra
    assert sweep.fingerprint({"policy_digest": "a"}) != sweep.fingerprint({"policy_digest": "b"})
    with pytest.raises(TypeError, match="unknown sweep field"):
        sweep.with_overrides(episode=3)


def test_the_activation_setting_is_fingerprinted_and_absent_when_exact() -> None:
    """``policy.tanh = "exact"`` is what every sweep ran before the field existed: it is left
    out of the definition's data, so their fingerprints (and results files) stay valid;
    ``"fast"`` is in it and changes the fingerprint (no file mixes the two)."""
    sweep = load_sweep("quick")
    assert sweep.policy.tanh == "fast" and load_sweep("paper").policy.tanh == "fast"
    exact = sweep.with_overrides(policy={**sweep.to_dict()["policy"], "tanh": "exact"})
    assert "tanh" not in exact.to_dict()["policy"] and sweep.to_dict()["policy"]["tanh"] == "fast"
    before = {key: value for key, value in sweep.to_dict()["policy"].items() if key != "tanh"}
    assert exact.fingerprint() == sweep.with_overrides(policy=before).fingerprint()
    assert exact.fingerprint() != sweep.fingerprint()
    assert sweep_from_dict(sweep.to_dict()) == sweep and sweep_from_dict(exact.to_dict()) == exact


@pytest.mark.parametrize("tanh", ["exact", "fast"])
def test_build_policy_sets_the_networks_activations(tanh: str) -> None:
    from uas_sep_env.baselines.network import Tanh

    from uas_sep_env.apps.experiments.runner import build_policy
    from uas_sep_env.layout import ObservationLayout

    sweep = load_sweep("quick")
    sweep = sweep.with_overrides(policy={"kind": "ppo_untrained", "tanh": tanh})
    policy = build_policy(sweep, ObservationLayout())
    flags = [m.fast for m in policy.network.modules() if isinstance(m, Tanh)]
    assert flags and all(flag == (tanh == "fast") for flag in flags)


@pytest.mark.parametrize(
    ("text", "error", "match"),
    [
        ('name = "x"\nR = [0.1]\nseed = 18446744073709551616', ValueError,
         r"seed must be an int in \[0, 4294967295\], got 18446744073709551616"),
        ('name = "x"\nfilters = ["none"]\nR = [0.1]\nseed = 4294967295\nepisodes = 2', ValueError,
         r"seed \+ episodes - 1 = 4294967296 exceeds 2\*\*32 - 1"),
        ('name = "x"\nR = [0.1]\nseed = -1', ValueError, r"seed must be an int in \[0, "),
        ('name = "x"\nR = [0.1]\n[[filter_grid]]\nR_max = [0.5]\nalpha_s = [1e300]', ValueError,
         r"filter_grid.alpha_s\[0\] must be in \(0, 3600\] s, got 1e\+300"),
        ('name = "x"\nR = [0.1]\n[degradation]\nkappa_pos_m = 1e300', ValueError,
         r"degradation.kappa_pos_m must be in \(0, 10000\] m, got 1e\+300"),
        ('name = "x"\nR = [0.1]\n[degradation]\nkappa_speed_mps = 1e300', ValueError,
         r"degradation.kappa_speed_mps must be in \(0, 100\] m/s"),
        ('name = "x"\nR = [0.1]\n[degradation]\nalpha_s = inf', ValueError, r"degradation.alpha_s must be in"),
        ('name = "x"\nfilters = ["none"]\nR = {start = 0.0, stop = 1.0, step = 1e300}', ValueError, None),
    ],
)
def test_huge_sweep_numbers_give_one_clear_error(tmp_path: Path, text: str, error: type[Exception],
                                                 match: str | None) -> None:
    path = tmp_path / "big.toml"
    path.write_text(text)
    if match is None:  # a step wider than the range: just the start
        assert load_sweep(path).R == (0.0,)
        return
    with pytest.raises(error, match=match) as info:
        load_sweep(path)
    assert str(path) in str(info.value)


def test_sweep_files_utf16_and_directories(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text('name = "x"\nR = [0.1]\n', encoding="utf-16")
    with pytest.raises(ValueError, match=r"s\.toml is not UTF-8 text: it is UTF-16"):
        load_sweep(path)
    folder = tmp_path / "d.json"
    folder.mkdir()
    with pytest.raises(ValueError, match=r"sweep file .*d\.json is a directory"):
        load_sweep(folder)
    listed = tmp_path / "l.json"
    listed.write_text('["name", "R"]')
    with pytest.raises(TypeError, match=r"l\.json must hold one table/object"):
        load_sweep(listed)


# ---------------------------------------------------------------------- plan size
def _quickly(action, seconds: float = 2.0):  # type: ignore[no-untyped-def]
    import time

    start = time.perf_counter()
    try:
        return action()
    finally:
        assert time.perf_counter() - start < seconds, "the plan was materialised before it was sized"


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ('name = "x"\nfilters = ["none"]\nR = {start = 0.0, stop = 1.0, step = 1e-12}',
         r"R: \{start, stop, step\} expands to 1000000000001 values; at most 100000"),
        ('name = "x"\nfilters = ["none"]\nR = {start = 0.0, stop = 1.0, step = 5e-324}',
         r"R: \{start, stop, step\} expands to .* values; at most 100000"),
        ('name = "x"\nfilters = ["none"]\nR = [0.0, 1.0]\nepisodes = 1_000_000_000_000',
         r"2 configurations x 1000000000000 episodes = 2000000000000 episodes; at most 10000000"),
        ('name = "x"\nfilters = ["none", "action"]\nR = {start = 0.0, stop = 1.0, step = 0.001}\n'
         f"[[filter_grid]]\nR_max = {[i / 100 for i in range(101)]}\nalpha_s = [1.0, 2.0, 3.0, 4.0]",
         r"the sweep lists 405405 configurations"),
    ],
)
def test_astronomical_plans_are_refused_before_materialising(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "huge.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        _quickly(lambda: load_sweep(path))


def test_huge_grids_are_sized_arithmetically() -> None:
    from uas_sep_env.apps.experiments.spec import MAX_PLAN_CONFIGURATIONS, MAX_PLAN_EPISODES

    assert (MAX_PLAN_EPISODES, MAX_PLAN_CONFIGURATIONS) == (10_000_000, 100_000)
    wide = FilterGrid(tuple(round(i / 4000, 10) for i in range(4001)), tuple(float(a) for a in range(1, 3001)))
    with pytest.raises(ValueError, match=r"lists 12003000 \(R_max, alpha_s\) pairs.*at most 100000"):
        _quickly(lambda: SweepDefinition(name="w", R=(0.0,), filters=("observation",), filter_grid=(wide,)))
    paper = load_sweep("paper")
    with pytest.raises(ValueError, match="at most 10000000"):
        _quickly(lambda: paper.with_overrides(episodes=10**12))
    assert paper.total_episodes == len(paper.configurations()) * paper.episodes == 35_700
    edge = SweepDefinition(name="edge", R=(0.0,), filters=("none",), episodes=MAX_PLAN_EPISODES)
    assert edge.total_episodes == MAX_PLAN_EPISODES


def test_dry_run_refuses_a_huge_plan_at_once(capsys: pytest.CaptureFixture[str]) -> None:
    from uas_sep_env.apps.cli import main

    assert _quickly(lambda: main(["sweep", "paper", "--dry-run", "--policy", "hold", "--episodes", str(10**12)])) == 2
    err = capsys.readouterr().err
    assert "at most 10000000" in err and len(err.strip().splitlines()) == 1


def test_dry_run_chunk_count_equals_the_plan(tiny_sweep, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    from uas_sep_env.apps.experiments.cli import planned_chunks
    from uas_sep_env.apps.experiments.runner import plan_chunks

    for sweep in (tiny_sweep, load_sweep("paper"), load_sweep("quick")):
        for rows in (1, 3, 7, 64, 512, 10**6):
            for workers in (1, 2, 3):
                assert planned_chunks(sweep, rows, workers) == len(plan_chunks(sweep, set(), rows, workers))


# ---------------------------------------------------------------------- sweep names
@pytest.mark.parametrize("name", ["../escape", "/etc/passwd", ".hidden", "a/b", "a\\b", "", "sp ace", "x" * 101,
                                  "nul\x00", "..", "ünï"])
def test_sweep_names_that_are_not_plain_file_names_are_refused(tmp_path: Path, name: str) -> None:
    with pytest.raises((ValueError, TypeError), match="name"):
        SweepDefinition(name=name, R=(0.0,), filters=("none",))
    path = tmp_path / "n.json"
    path.write_text(json.dumps({"name": name, "R": [0.0], "filters": ["none"]}))
    with pytest.raises((ValueError, TypeError), match=r"\[A-Za-z0-9._-\]"):
        load_sweep(path)


@pytest.mark.parametrize("name", ["paper", "quick", "tiny", "a.b-c_D9", "x" * 100, "v1.2"])
def test_plain_sweep_names_are_accepted(name: str) -> None:
    assert SweepDefinition(name=name, R=(0.0,), filters=("none",)).name == name


def test_sweep_command_never_writes_outside_results(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    from uas_sep_env.apps.cli import main

    sweep = tmp_path / "s.json"
    sweep.write_text(json.dumps({"name": "../../escaped", "R": [0.0], "filters": ["none"], "episodes": 1,
                                 "policy": {"kind": "hold"}}))
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)
    assert main(["sweep", str(sweep), "--quiet", "--workers", "1"]) == 2
    assert "name" in capsys.readouterr().err
    assert not list(tmp_path.rglob("escaped*"))


def test_the_cli_tanh_override_keeps_results_files_apart(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """``uas-sep sweep --tanh`` overrides ``policy.tanh``: a results file opened with one setting
    refuses the other (``--max-chunks 0``: open and check the file, run nothing)."""
    from uas_sep_env.apps.cli import main

    results = tmp_path / "quick.jsonl"
    args = ["sweep", "quick", "--policy", "ppo_untrained", "--episodes", "1", "--results", str(results),
            "--max-chunks", "0", "--quiet"]
    assert main([*args, "--tanh", "exact"]) == 0
    assert main([*args, "--tanh", "exact"]) == 0  # the same definition opens it again
    capsys.readouterr()
    assert main(args) == 2  # the quick sweep's own "fast" is another definition
    assert "refusing to mix" in capsys.readouterr().err
