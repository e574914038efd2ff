"""``uas-sep evaluate`` and ``uas-sep train`` command lines."""

from __future__ import annotations

import json

from uas_sep_env.cli import build_parser, main, train_config_values
from uas_sep_env.training import TrainConfig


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
