"""Studies: paired settings across policies, stacks and scenarios; resume; refusal of another
study's file; the density scenario parameter."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from uas_sep_env.apps.experiments.study import Study, StudyConfig, StudyResultsError, read_study, run_study
from uas_sep_env.scenario import default_scenario
from uas_sep_env.scenario_density import with_flights
from uas_sep_env.stages.stack import StageStack

HERE = Path(__file__).parent
TINY = str(HERE / "tiny_scenario.toml")


def tiny_study(episodes: int = 2) -> Study:
    return Study("tiny", (
        StudyConfig("hold nominal", "hold", StageStack(), TINY),
        StudyConfig("rule R=0.5", "rule", StageStack(threat="adversarial", R=0.5), TINY),
        StudyConfig("rule R=0.5 + obs", "rule", StageStack(threat="adversarial", R=0.5, filter="observation"),
                    TINY, {"group": "filtered"}),
    ), episodes=episodes, seed=3, num_envs=2)


def test_run_resume_and_refuse(tmp_path: Path) -> None:
    study = tiny_study()
    path = run_study(study, tmp_path / "r.jsonl", workers=1)
    results = read_study(path, study)
    assert set(results) == {c.label for c in study.configs}
    assert all(len(v) == 2 for v in results.values())
    assert results["rule R=0.5 + obs"][0]["group"] == "filtered"
    # Paired seeds: the hold policy ignores observations, so its records are the same under a threat.
    assert [r["seed"] for r in results["hold nominal"]] == [3, 4]
    lines = path.read_text().splitlines()
    run_study(study, path, workers=1)  # everything recorded: nothing runs, nothing is added
    assert path.read_text().splitlines() == lines
    # A half-recorded setting is run again, its old lines dropped.
    path.write_text("\n".join(lines[:-1]) + "\n")
    run_study(study, path, workers=1)
    assert len(path.read_text().splitlines()) == len(lines)
    other = tiny_study(episodes=3)
    with pytest.raises(StudyResultsError, match="another study"):
        run_study(other, path, workers=1)
    bad = tmp_path / "bad.jsonl"
    bad.write_text("{not json\n")
    with pytest.raises(StudyResultsError, match="not a JSON line"):
        read_study(bad, study)


def test_two_workers_give_the_same_records(tmp_path: Path) -> None:
    study = tiny_study()
    one = read_study(run_study(study, tmp_path / "a.jsonl", workers=1), study)
    two = read_study(run_study(study, tmp_path / "b.jsonl", workers=2), study)
    assert one == two  # NaN fields are written as null, so records compare exactly


def test_density_scenarios() -> None:
    base = default_scenario()
    for flights in (30, 100, 130):
        scenario = with_flights(base, flights)
        assert scenario.n_flights == flights and scenario.spawn_window_s == base.spawn_window_s
        assert [r.waypoints for r in scenario.routes] == [r.waypoints for r in base.routes]
    with pytest.raises(ValueError, match="spawn window"):
        with_flights(base, 260)
    with pytest.raises(ValueError):
        with_flights(base, 3)


def test_study_command(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    from uas_sep_env.apps.cli import main

    assert main(["study", "nope"]) == 2
    results = tmp_path / "density.jsonl"
    results.write_text(json.dumps({"config": "x", "episode": 0, "study_fingerprint": "other"}) + "\n")
    assert main(["study", "density", "--results", str(results), "--episodes", "1"]) == 2
    assert "another study" in capsys.readouterr().err


def test_predictive_study_reads_its_baselines_from_the_paper_sweep(tmp_path: Path) -> None:
    """The predictive sweep flies only the new filters; the report joins the paper sweep's own
    episodes (same seeds) for no filter, Algorithm 1 and the observation filter."""
    from uas_sep_env.apps.experiments.spec import load_sweep
    from uas_sep_env.apps.experiments.studies_predictive import (
        FLOWN,
        PAPER_BASELINES,
        PREDICTIVE_R,
        predictive_grid,
        write_predictive_report,
    )

    sweep = load_sweep("predictive")
    configs = sweep.configurations()
    assert {c.filter for c in configs} == set(FLOWN.values()) and len(configs) == 4 * len(PREDICTIVE_R) == 24
    assert {c.R_max for c in configs} == {0.7} and sweep.seed == 0 and sweep.episodes == 100
    grid = predictive_grid(tmp_path / "absent.jsonl")
    for name in PAPER_BASELINES:
        for R in PREDICTIVE_R:
            assert sorted(int(r["episode"]) for r in grid[(name, R)]) == list(range(100)), (name, R)
    assert not any(grid[(name, R)] for name in FLOWN for R in PREDICTIVE_R)
    assert grid[("no filter", 1.0)][0]["filter"] == "none"
    assert {r["R_max"] for r in grid[("CBF (Algorithm 1)", 0.4)]} == {0.7}
    assert sum(r["nmac_count"] for r in grid[("no filter", 1.0)]) == 2149     # the published 21.49
    table, _ = write_predictive_report(tmp_path / "absent.jsonl", tmp_path)
    text = table.read_text()
    assert "| predictive | 0 | (not run) |" in text and "| no filter | 1 | 21.49 ± 0.80 |" in text


def test_robust_study_and_its_verdict(tmp_path: Path) -> None:
    """The robust sweep flies the shipped robust PPO (the nominal half is the paper sweep's);
    the verdict compares the combination with the better single measure, paired."""
    from uas_sep_env.baselines.ppo import shipped_checkpoint_path

    from uas_sep_env.apps.experiments.spec import load_sweep
    from uas_sep_env.apps.experiments.studies_robust import ROBUST_FILTERS, ROBUST_R, robust_grid, verdict

    sweep = load_sweep("robust")
    assert Path(sweep.policy.checkpoint).resolve() == shipped_checkpoint_path("ppo_robust.pt").resolve()
    assert len(sweep.configurations()) == len(ROBUST_R) * 5
    grid = robust_grid(tmp_path / "absent.jsonl")
    assert all(len(grid[("nominal PPO", name, R)]) == 100 for name in ROBUST_FILTERS for R in ROBUST_R)
    assert not any(grid[("robust PPO", name, R)] for name in ROBUST_FILTERS for R in ROBUST_R)
    alone = {k: 2.0 + (k % 3) for k in range(100)}
    filtered = {k: 1.0 + (k % 2) for k in range(100)}          # the better single measure
    assert verdict({k: filtered[k] - 1.0 for k in alone}, alone, filtered)[0] == "complementary"
    assert verdict({k: filtered[k] + 1.0 for k in alone}, alone, filtered)[0] == "in conflict"
    word, d = verdict(dict(filtered), alone, filtered)
    assert word == "redundant" and d.mean == 0.0


def test_settings_batched_together_give_the_same_records(tmp_path: Path) -> None:
    """Settings that differ only in R / R_max share a batch with per-row intensities; every
    record equals the one the setting gives flown alone."""
    from uas_sep_env.apps.experiments.study import setting_groups

    configs = (StudyConfig("rule R=0.25", "rule", StageStack(threat="adversarial", R=0.25), TINY),
               StudyConfig("rule R=0.75 + obs 0.4", "rule",
                           StageStack(threat="adversarial", R=0.75, filter="observation", R_max=0.4), TINY),
               StudyConfig("rule R=0.75", "rule", StageStack(threat="adversarial", R=0.75), TINY),
               StudyConfig("rule R=0.25 + obs 0.7", "rule",
                           StageStack(threat="adversarial", R=0.25, filter="observation", R_max=0.7), TINY))
    together = Study("batched", configs, episodes=2, seed=5, num_envs=4)
    alone = Study("batched", configs, episodes=2, seed=5, num_envs=1)
    assert [[c.label for c in g] for g in setting_groups(configs, 2, 4)] == [
        ["rule R=0.25", "rule R=0.75"], ["rule R=0.75 + obs 0.4", "rule R=0.25 + obs 0.7"]]
    assert len(setting_groups(configs, 2, 1)) == 4
    a = read_study(run_study(together, tmp_path / "a.jsonl", workers=1), together)
    b = read_study(run_study(alone, tmp_path / "b.jsonl", workers=1), alone)
    assert a.keys() == b.keys() == {c.label for c in configs}
    for label in a:
        assert a[label] == b[label], label
    assert a["rule R=0.25"] != a["rule R=0.75"]
    with pytest.raises(ValueError, match="only in R and R_max"):
        StageStack.batched_stages([configs[0].stack, configs[1].stack])


def test_adversary_at_zero_intensity_flies_like_no_threat(tiny_scenario) -> None:  # type: ignore[no-untyped-def]
    """What lets a study batch R = 0 with R > 0: the adversary at R = 0 is the identity."""
    from uas_sep_env.baselines import RuleBasedPolicy

    from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv
    from uas_sep_env.apps.evaluation.batched import fly_stacks

    policy = RuleBasedPolicy(UASSepTorchEnv(num_envs=1, scenario=tiny_scenario).layout)
    for filter_name in ("none", "observation", "action"):
        plain = fly_stacks(policy, [StageStack(filter=filter_name)], 3, 3, scenario=tiny_scenario)[0]
        zero = fly_stacks(policy, [StageStack(threat="adversarial", R=0.0, filter=filter_name)], 3, 3,
                          scenario=tiny_scenario)[0]
        assert plain == zero, filter_name


def test_density_study_reads_the_default_density_from_the_paper_sweep(tmp_path: Path) -> None:
    from uas_sep_env.apps.experiments.studies import DENSITIES, PAPER_DENSITY, density_study, write_density_report

    study = density_study()
    assert {c.tags["density"] for c in study.configs} == set(DENSITIES) - {PAPER_DENSITY}
    assert len(study.configs) == 6 * (len(DENSITIES) - 1)
    assert with_flights(default_scenario(), PAPER_DENSITY).routes == default_scenario().routes
    table, _ = write_density_report(study, {}, tmp_path)
    text = table.read_text()
    assert "| 65 | 0.5 | observation filter | 0.07 ± 0.06 |" in text and "| 30 | 0 | no filter | (not run) |" in text


def test_read_study_reads_a_committed_archive(tmp_path: Path) -> None:
    import gzip

    study = tiny_study(episodes=1)
    path = run_study(study, tmp_path / "r.jsonl", workers=1)
    archive = tmp_path / "r.jsonl.gz"
    archive.write_bytes(gzip.compress(path.read_bytes()))
    assert read_study(archive, study) == read_study(path, study) != {}


def test_predictive_targets_are_judged_on_their_paired_intervals() -> None:
    """A point estimate inside a target is not enough: +0.08 NMAC/episode at R = 0 whose paired
    interval reaches above +0.10 misses; a higher observation + predictive mean whose paired
    interval holds 0 is not "worse"; one whose interval lies above 0 is."""
    from uas_sep_env.apps.experiments.studies_predictive import _targets

    def records(values: list[float]) -> list[dict]:
        return [{"episode": e, "nmac_count": v} for e, v in enumerate(values)]

    zeros = [0.0] * 100
    grid = {("no filter", 0.0): records(zeros), ("predictive", 0.0): records([1.0] * 8 + [0.0] * 92),
            ("no filter", 1.0): records([20.0] * 100), ("predictive", 1.0): records([3.0, 3.5] * 50),
            ("observation", 0.6): records(zeros), ("observation + predictive", 0.6): records([1.0] + [0.0] * 99),
            ("observation", 0.8): records(zeros), ("observation + predictive", 0.8): records([1.0] * 20 + [0.0] * 80)}
    lines = _targets(grid)
    predictive = next(line for line in lines if line.startswith("- **predictive**"))
    assert "paired difference +0.08 [+0.03, +0.13] (target: interval at most +0.10; missed)" in predictive
    assert "16 % [16, 16] of 20.00 unfiltered (target: interval at most 20 %; met)" in predictive
    assert any("not significantly worse" in line and line.endswith("missed at R = 0.8") for line in lines)
