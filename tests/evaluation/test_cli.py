"""``uas-sep evaluate`` and ``uas-sep train`` command lines."""

from __future__ import annotations

import json

import pytest

from uas_sep_env.apps.cli import build_parser, main, train_config_values
from uas_sep_env.apps.training import TrainConfig


def test_evaluate_command(tiny_scenario, tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps(tiny_scenario.to_dict()))
    csv_path = tmp_path / "out.csv"
    rc = main(["evaluate", "--policy", "rule", "--episodes", "2", "--num-envs", "2",
               "--scenario", str(path), "--csv", str(csv_path)])
    assert rc == 0
    assert "nmac_count" in capsys.readouterr().out
    assert len(csv_path.read_text().splitlines()) == 3


def test_train_command_parses(tmp_path) -> None:  # type: ignore[no-untyped-def]
    args = build_parser().parse_args(["train", "--iterations", "2", "--num-envs", "4",
                                      "--out-dir", str(tmp_path), "--degradation-r", "0.5"])
    assert args.iterations == 2 and args.num_envs == 4 and args.degradation_r == 0.5
    assert args.func.__name__ == "_train"


def test_every_train_flag_reaches_the_config(tmp_path) -> None:  # type: ignore[no-untyped-def]
    config_file = tmp_path / "cfg.json"
    config_file.write_text(json.dumps({"seed": 1, "gamma": 0.95, "nmac_entry_penalty": 5.0}))
    args = build_parser().parse_args([
        "train", "--config", str(config_file), "--seed", "7", "--num-envs", "3", "--rollout-steps", "5",
        "--iterations", "2", "--max-wall-time-s", "60", "--num-threads", "1", "--eval-every", "4",
        "--final-eval-episodes", "0", "--degradation-r", "0.25", "--degradation-model", "uniform",
        "--nmac-entry-penalty", "12.5", "--init-checkpoint", "start.pt", "--out-dir", str(tmp_path),
    ])
    config = TrainConfig.from_dict(train_config_values(args))
    assert (config.seed, config.num_envs, config.rollout_steps, config.iterations) == (7, 3, 5, 2)
    assert (config.max_wall_time_s, config.num_threads, config.eval_every) == (60.0, 1, 4)
    assert (config.final_eval_episodes, config.degradation_r, config.degradation_model) == (0, 0.25, "uniform")
    assert (config.nmac_entry_penalty, config.init_checkpoint, config.out_dir) == (12.5, "start.pt", str(tmp_path))
    assert config.gamma == 0.95  # from the file, no flag given


def _scenario_file(tiny_scenario, tmp_path):  # type: ignore[no-untyped-def]
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps(tiny_scenario.to_dict()))
    return path


def test_evaluate_any_threat_and_filter(tiny_scenario, tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    path = _scenario_file(tiny_scenario, tmp_path)
    out = tmp_path / "summary.json"
    rc = main(["evaluate", "--policy", "hold", "--episodes", "2", "--num-envs", "2", "--scenario", str(path),
               "--threat", "uniform", "--degradation-r", "0.5", "--filter", "action", "--r-max", "0.6",
               "--gamma", "0.3", "--json", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "uniform R=0.5 + action R_max=0.6" in text and "override_rate" in text
    summary = json.loads(out.read_text())
    assert summary["setting"] == "uniform R=0.5 + action R_max=0.6"
    assert 0.0 <= summary["summary"]["override_rate"]["mean"] <= 1.0


def test_evaluate_policy_by_module_attribute(tiny_scenario, tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    path = _scenario_file(tiny_scenario, tmp_path)
    assert main(["evaluate", "--policy", "uas_sep_env.baselines:HoldSpeed", "--episodes", "1",
                 "--scenario", str(path)]) == 0
    assert "speed_changes" in capsys.readouterr().out


def test_evaluate_rejects_unknown_names(tiny_scenario, tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    path = _scenario_file(tiny_scenario, tmp_path)
    for flags, message in ((["--filter", "magic"], "unknown filter 'magic'; choose one of none, observation"),
                           (["--threat", "gaussian", "--degradation-r", "0.5"], "unknown threat model 'gaussian'"),
                           (["--policy", "nobody"], "unknown policy 'nobody'"),
                           (["--policy", "no_such_module:x"], "cannot import module")):
        assert main(["evaluate", "--episodes", "1", "--scenario", str(path), *flags]) == 2
        assert message in capsys.readouterr().err


def test_benchmark_command(tiny_scenario, tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    path = _scenario_file(tiny_scenario, tmp_path)
    out = tmp_path / "rule.json"
    assert main(["benchmark", "rule", "--episodes", "2", "--scenario", str(path), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| rule |" in text and "adversarial R=1 + action R_max=0.7" in text
    assert "adversarial R=1 + certified R_max=1" in text and "adversarial R=1 + predictive R_max=0.7" in text
    result = json.loads(out.read_text())
    assert len(result["conditions"]) == 25  # 5 R x {none, observation, CBF, predictive, certified}
    row = result["row"]
    assert row["episodes"] == 2 and row["nominal_nmac"]["n"] == 2
    assert set(result["conditions"]["nominal"]) >= {"nmac_count", "mean_min_separation_m", "episode_cost"}


def test_benchmark_from_the_paper_sweep_and_the_table(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    """The shipped PPO's leaderboard row read from the paper sweep's committed results: the
    protocol's conditions are the sweep's own settings on the same seeds."""
    from pathlib import Path

    paper = Path(__file__).parents[2] / "results" / "paper.jsonl.gz"
    out = tmp_path / "ppo.json"
    assert main(["benchmark", "ppo", "--from-sweep", str(paper), "--json", str(out)]) == 0
    row = json.loads(out.read_text())["row"]
    assert row["episodes"] == 100 and row["nominal_nmac"]["mean"] == pytest.approx(0.03)
    # the degraded column averages R = 0.25, 0.5, 0.75, 1 per episode: 0.12, 1.61, 9.73, 21.49
    assert row["degraded_nmac"]["mean"] == pytest.approx((0.12 + 1.61 + 9.73 + 21.49) / 4)
    assert row["degraded_nmac_certified"]["n"] == 0  # the paper sweep flies no certified filter: "-"
    capsys.readouterr()
    assert main(["benchmark", "--table", str(out), str(out)]) == 0
    assert capsys.readouterr().out.count("| ppo |") == 2
    assert main(["benchmark", "ppo", "--from-sweep", str(paper), "--episodes", "101", "--json", str(out),
                 "--overwrite"]) == 2
    assert "lacks episodes" in capsys.readouterr().err
