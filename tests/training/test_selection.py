"""Checkpoint selection: the score, the candidate pool, and a robust smoke run whose screen
and confirmation cover nominal and deterministic-adversary conditions."""

from __future__ import annotations

import csv
import json
import math

import pytest
import torch
from uas_sep_env.baselines.ppo import PPOPolicy, load_checkpoint

from uas_sep_env.apps.training import TrainConfig, selection_score, train
from uas_sep_env.apps.training.ppo import metrics_columns
from uas_sep_env.apps.training.selection import CandidatePool


def _summary(nmac: float, completed: float = 1.0, delay: float = 0.05) -> dict[str, tuple[float, float]]:
    return {
        "nmac_count": (nmac, 0.1),
        "completed_fraction": (completed, 0.0),
        "mean_delay_fraction": (delay, 0.0),
    }


def test_selection_score_combines_nominal_adversarial_and_constraints() -> None:
    assert selection_score({"nominal": _summary(0.3)}, 0.01) == pytest.approx(0.3)
    both = {"nominal": _summary(0.02), "R1": _summary(10.0), "R0.5": _summary(2.0)}
    assert selection_score(both, 0.01) == pytest.approx(0.02 + 0.01 * 6.0)
    assert selection_score(both, 0.0) == pytest.approx(0.02)
    # The constraints apply to the worst condition: 2 points of completion below 99 % under
    # the adversary cost 100 * 0.02, a 15 % nominal delay costs 10 * 0.05.
    late = {"nominal": _summary(0.0, delay=0.15), "R1": _summary(10.0, completed=0.97)}
    assert selection_score(late, 0.01) == pytest.approx(0.1 + 2.0 + 0.5)
    # A robust checkpoint beats a nominal-only one that is slightly safer nominally.
    robust = {"nominal": _summary(0.05), "R1": _summary(10.0), "R0.5": _summary(1.0)}
    brittle = {"nominal": _summary(0.02), "R1": _summary(21.5), "R0.5": _summary(1.6)}
    assert selection_score(robust, 0.01) < selection_score(brittle, 0.01)
    with pytest.raises(KeyError, match="nominal"):
        selection_score({"R1": _summary(1.0)}, 0.01)


def test_candidate_pool_keeps_the_best_and_deletes_the_rest(tmp_path) -> None:  # type: ignore[no-untyped-def]
    pool = CandidatePool(tmp_path / "candidates", size=2)

    def write(path):  # type: ignore[no-untyped-def]
        path.write_text("x")

    assert pool.offer(10, 3.0, write) and pool.offer(20, 1.0, write)
    assert not pool.offer(30, 5.0, write)  # worse than both kept
    assert pool.offer(40, 1.0, write)  # ties go to the later checkpoint
    assert [c.iteration for c in pool.candidates] == [40, 20]
    assert sorted(p.name for p in (tmp_path / "candidates").iterdir()) == ["iter_000020.pt", "iter_000040.pt"]
    assert not pool.offer(50, math.nan, write)
    assert not CandidatePool(tmp_path / "none", size=0).offer(1, 0.0, write)


def test_selection_seed_ranges_are_validated() -> None:
    with pytest.raises(ValueError, match="benchmark seeds 0-99"):
        TrainConfig(eval_seed=50)
    with pytest.raises(ValueError, match="benchmark seeds 0-99"):
        TrainConfig(confirm_seed=0)
    with pytest.raises(ValueError, match="overlap the screen seeds"):
        TrainConfig(eval_seed=1000, eval_episodes=20, confirm_seed=1010)
    TrainConfig(confirm_seed=0, confirm_candidates=0)  # no confirmation: its seeds are unused
    with pytest.raises(ValueError, match=r"selection_r values must be in \(0, 1\]"):
        TrainConfig(selection_r=(0.0,))
    with pytest.raises(ValueError, match="selection_r must be in"):
        TrainConfig(selection_r=(1.5,))
    assert TrainConfig.from_dict({"selection_r": [1.0, 0.25]}).selection_r == (1.0, 0.25)
    assert TrainConfig(degradation_r=0.5).selection_conditions() == (1.0, 0.5)
    assert TrainConfig().selection_conditions() == ()
    assert TrainConfig(selection_r=(0.75,)).selection_conditions() == (0.75,)


def _robust_config(out: str, **overrides) -> TrainConfig:  # type: ignore[no-untyped-def]
    values = dict(
        num_envs=4, rollout_steps=16, iterations=6, eval_every=2, eval_episodes=2,
        confirm_candidates=2, confirm_episodes=3, final_eval_episodes=0, minibatch_size=64,
        embed_dim=16, num_heads=2, degradation_r=0.8, degradation_schedule="linear",
        degradation_r_start=0.2, degradation_ramp_fraction=0.5, selection_r=(1.0, 0.5),
        out_dir=out, progress=False,
    )
    values.update(overrides)
    return TrainConfig(**values)


def test_robust_run_records_what_was_evaluated(tiny_scenario, tmp_path) -> None:  # type: ignore[no-untyped-def]
    config = _robust_config(str(tmp_path / "run"))
    result = train(config, scenario=tiny_scenario, eval_scenario=tiny_scenario)
    out = tmp_path / "run"
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert list(rows[0]) == metrics_columns(config)
    # The schedule: 0.2 at iteration 1 to 0.8 at iteration 3 (ramp over half of 6), then 0.8.
    assert [round(float(r["degradation_r"]), 4) for r in rows] == [0.2, 0.5, 0.8, 0.8, 0.8, 0.8]
    screened = [r for r in rows if r["screen_score"] != ""]
    assert [int(r["iteration"]) for r in screened] == [2, 4, 6]
    for r in screened:
        for name in ("eval", "eval_R1", "eval_R0.5"):
            assert r[f"{name}_nmac_per_episode"] != "" and r[f"{name}_completed_fraction"] != ""
    run = json.loads((out / "run.json").read_text())
    assert run["screen"]["conditions"] == ["nominal", "R1", "R0.5"] and run["screen"]["episodes"] == 2
    selection = run["selection"]
    assert selection["episodes"] == 3 and selection["seed"] == 2_000_000
    assert selection["conditions"] == ["nominal", "R1", "R0.5"]
    assert "deterministic" in selection["adversary"]
    iterations = [c["iteration"] for c in selection["candidates"]]
    assert 6 in iterations and len(iterations) <= 3  # two best screens and the last checkpoint
    for c in selection["candidates"]:
        assert set(c["results"]) == {"nominal", "R1", "R0.5"}
    chosen = min(selection["candidates"], key=lambda c: (c["confirmed_score"], -c["iteration"]))
    assert selection["chosen_iteration"] == chosen["iteration"] == result.selection["chosen_iteration"]
    # best.pt holds the chosen candidate's weights.
    best_actor = load_checkpoint(out / "best.pt")[0]
    source = out / chosen["checkpoint"]
    assert load_checkpoint(source)[2]["iteration"] == chosen["iteration"]
    for a, b in zip(best_actor.state_dict().values(), load_checkpoint(source)[0].state_dict().values(),
                    strict=True):
        assert torch.equal(a, b)
    assert len(list(csv.DictReader((out / "selection.csv").open()))) == len(iterations)
    PPOPolicy.load(out / "last.pt")


def test_same_seed_same_robust_run(tiny_scenario, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """R-contamination draws from the transform's generator, seeded by the config."""
    runs = []
    for name in ("a", "b"):
        config = _robust_config(str(tmp_path / name), iterations=3, eval_every=3,
                                confirm_candidates=0, degradation_r=0.5, degradation_schedule="constant")
        train(config, scenario=tiny_scenario, eval_scenario=tiny_scenario)
        rows = list(csv.DictReader((tmp_path / name / "metrics.csv").open()))
        runs.append([{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows])
        runs[-1].append(load_checkpoint(tmp_path / name / "last.pt")[0].state_dict())
    *rows_a, weights_a = runs[0]
    *rows_b, weights_b = runs[1]
    assert rows_a == rows_b
    for key in weights_a:
        assert torch.equal(weights_a[key], weights_b[key])
