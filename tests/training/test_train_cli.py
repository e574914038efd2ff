"""The robust-training and selection flags of ``uas-sep train`` reach the TrainConfig."""

from __future__ import annotations

from uas_sep_env.apps.cli import build_parser, train_config_values
from uas_sep_env.apps.training import TrainConfig


def test_robust_training_flags_reach_the_config(tmp_path) -> None:  # type: ignore[no-untyped-def]
    args = build_parser().parse_args([
        "train", "--degradation-r", "0.9", "--degradation-schedule", "linear",
        "--degradation-r-start", "0.3", "--degradation-ramp-fraction", "0.4", "--learning-rate", "2e-4",
        "--degradation-row-fraction", "0.5",
        "--eval-episodes", "20", "--selection-r", "1.0", "0.25", "--selection-degraded-weight", "0.02",
        "--confirm-candidates", "4", "--confirm-episodes", "50", "--confirm-seed", "3000000",
        "--out-dir", str(tmp_path), "--resume",
    ])
    config = TrainConfig.from_dict(train_config_values(args))
    assert (config.degradation_r, config.degradation_schedule, config.degradation_r_start) == (0.9, "linear", 0.3)
    assert (config.degradation_ramp_fraction, config.learning_rate, config.eval_episodes) == (0.4, 2e-4, 20)
    assert config.degradation_row_fraction == 0.5
    assert config.degradation_model == "contamination"  # the default model under degradation
    assert (config.selection_r, config.selection_degraded_weight) == ((1.0, 0.25), 0.02)
    assert (config.confirm_candidates, config.confirm_episodes, config.confirm_seed) == (4, 50, 3_000_000)
    assert args.resume and not args.overwrite
    nominal = build_parser().parse_args(["train", "--selection-r", "--out-dir", str(tmp_path)])
    assert TrainConfig.from_dict(train_config_values(nominal)).selection_r == ()


def test_lagrangian_flags_reach_the_config(tmp_path, cli_error) -> None:  # type: ignore[no-untyped-def]
    args = build_parser().parse_args([
        "train", "--cost-limit", "2", "--lagrangian-lr", "0.02", "--lagrangian-multiplier-init", "1",
        "--lagrangian-upper-bound", "20", "--out-dir", str(tmp_path),
    ])
    config = TrainConfig.from_dict(train_config_values(args))
    assert (config.cost_limit, config.lagrangian_lr) == (2.0, 0.02)
    assert (config.lagrangian_multiplier_init, config.lagrangian_upper_bound) == (1.0, 20.0)
    plain = TrainConfig.from_dict(train_config_values(build_parser().parse_args(["train"])))
    assert plain.cost_limit is None
    assert "needs cost_limit" in cli_error(["train", "--lagrangian-lr", "0.1", "--out-dir", str(tmp_path)], "train")
    assert "--cost-limit" in cli_error(["train", "--cost-limit", "-1"], "train")
