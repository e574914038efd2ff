"""Shipped training recipes load and validate; ``--recipe`` reaches the config under
``--config`` and the flags; the learning-rate schedule and the screen start do what the
config says; a few iterations of the fast recipe run, reproducibly."""

from __future__ import annotations

import csv
import dataclasses
import json

import pytest
import torch
from uas_sep_env.baselines.ppo import load_checkpoint

from uas_sep_env.apps.cli import build_parser, train_config_values
from uas_sep_env.apps.training import TrainConfig, train
from uas_sep_env.apps.training.recipe import load_recipe, recipe_names, recipe_values


def test_every_shipped_recipe_validates() -> None:
    assert "fast15" in recipe_names()
    for name in recipe_names():
        assert isinstance(load_recipe(name), TrainConfig)


def test_fast15_is_a_fixed_iteration_run_capped_at_15_minutes() -> None:
    config = load_recipe("fast15")
    assert config.max_wall_time_s is not None and config.max_wall_time_s <= 900.0
    assert config.init_checkpoint is None and config.degradation_r is None  # from scratch, nominal
    assert config.fast_tanh and config.lr_end_fraction < 1.0 and config.eval_start_iteration > 0
    assert config.eval_seed >= 100 and config.confirm_seed >= 100  # never the benchmark seeds
    assert config.average_last and config.confirm_candidates > 0  # weight averages, chosen on validation
    assert config.num_threads == 2  # both cores of the 2-core machine its runs were measured on


def test_unknown_recipe_is_refused(cli_error) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match="recipe must be one of"):
        recipe_values("nope")
    cli_error(["train", "--recipe", "nope"], "train")


def test_recipe_then_config_then_flags(tmp_path) -> None:  # type: ignore[no-untyped-def]
    override = tmp_path / "over.json"
    override.write_text(json.dumps({"num_envs": 8, "seed": 3}))
    args = build_parser().parse_args(["train", "--recipe", "fast15", "--config", str(override), "--seed", "7",
                                      "--out-dir", str(tmp_path / "run")])
    config = TrainConfig.from_dict(train_config_values(args))
    expected = load_recipe("fast15")
    assert (config.num_envs, config.seed, config.out_dir) == (8, 7, str(tmp_path / "run"))
    assert (config.epochs, config.minibatch_size, config.lr_end_fraction) == (
        expected.epochs, expected.minibatch_size, expected.lr_end_fraction)


def test_learning_rate_falls_linearly_over_the_iterations() -> None:
    config = TrainConfig(learning_rate=1e-3, lr_end_fraction=0.1, iterations=11)
    assert config.learning_rate_at(1) == pytest.approx(1e-3)
    assert config.learning_rate_at(6) == pytest.approx(0.55e-3)
    assert config.learning_rate_at(11) == pytest.approx(1e-4)
    assert config.learning_rate_at(50) == pytest.approx(1e-4)
    assert TrainConfig(learning_rate=1e-3).learning_rate_at(500) == 1e-3
    with pytest.raises(ValueError, match="lr_end_fraction"):
        TrainConfig(lr_end_fraction=1.5)
    with pytest.raises(ValueError, match="iteration"):
        config.learning_rate_at(0)
    with pytest.raises(TypeError, match="fast_tanh"):
        TrainConfig(fast_tanh=1)  # type: ignore[arg-type]


def test_clip_stays_then_falls_linearly_over_the_last_part() -> None:
    config = TrainConfig(clip_epsilon=0.2, clip_end_fraction=0.25, clip_decay_start=0.5, iterations=21)
    assert config.clip_epsilon_at(1) == pytest.approx(0.2)
    assert config.clip_epsilon_at(11) == pytest.approx(0.2)  # progress 0.5: the decay starts
    assert config.clip_epsilon_at(16) == pytest.approx(0.2 * (1 - 0.5 * 0.75))
    assert config.clip_epsilon_at(21) == pytest.approx(0.05)
    assert config.clip_epsilon_at(99) == pytest.approx(0.05)
    assert TrainConfig(clip_epsilon=0.3).clip_epsilon_at(500) == 0.3
    for bad in ({"clip_end_fraction": 0.0}, {"clip_end_fraction": 1.5}, {"clip_decay_start": -0.1}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            TrainConfig(**bad)


def test_the_trainer_applies_the_clip_schedule(tiny_scenario, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The schedule reaches ``ClipPPOLoss``: the same seed with a clip that falls from the
    first iteration (to 2e-5, inside the ratios' spread) trains differently from the
    constant clip (the first update, at the full clip, is the same)."""
    losses = {}
    for name, fields in (("constant", {}), ("falling", {"clip_end_fraction": 1e-4})):
        config = dataclasses.replace(_small_fast15(str(tmp_path / name)), **fields)
        train(config, scenario=tiny_scenario, eval_scenario=tiny_scenario)
        losses[name] = [r["loss_objective"] for r in csv.DictReader((tmp_path / name / "metrics.csv").open())]
    assert losses["constant"][0] == losses["falling"][0]
    assert losses["constant"][1:] != losses["falling"][1:]


def test_set_clip_epsilon_fills_the_loss_buffer() -> None:
    from uas_sep_env.apps.training.learner import make_models, set_clip_epsilon
    from uas_sep_env.apps.training.ppo import _initial_networks
    from uas_sep_env.layout import ObservationLayout

    config = TrainConfig(embed_dim=16, num_heads=2)
    models = make_models(config, *_initial_networks(config, ObservationLayout()))
    set_clip_epsilon(models, 0.07)
    assert float(models.loss.clip_epsilon) == pytest.approx(0.07)


def test_screens_start_at_the_configured_iteration() -> None:
    config = TrainConfig(eval_every=5, eval_start_iteration=12)
    assert [i for i in range(1, 31) if config.screens_at(i)] == [15, 20, 25, 30]
    with pytest.raises(ValueError, match="eval_start_iteration"):
        TrainConfig(eval_start_iteration=-1)


def _small_fast15(out_dir: str) -> TrainConfig:
    """The fast recipe on a tiny scale: every field of it except the sizes and the budget."""
    return dataclasses.replace(
        load_recipe("fast15"), num_envs=4, rollout_steps=16, iterations=4, minibatch_size=64, embed_dim=16,
        num_heads=2, eval_every=2, eval_start_iteration=3, eval_episodes=2, confirm_candidates=1,
        confirm_episodes=2, final_eval_episodes=0, out_dir=out_dir, progress=False)


def test_small_fast15_run_is_reproducible(tiny_scenario, tmp_path) -> None:  # type: ignore[no-untyped-def]
    runs = []
    for name in ("a", "b"):
        config = _small_fast15(str(tmp_path / name))
        train(config, scenario=tiny_scenario, eval_scenario=tiny_scenario)
        rows = list(csv.DictReader((tmp_path / name / "metrics.csv").open()))
        runs.append(([{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows],
                     load_checkpoint(tmp_path / name / "last.pt")[0].state_dict()))
    (rows_a, weights_a), (rows_b, weights_b) = runs
    assert rows_a == rows_b and len(rows_a) == 4
    assert [r["iteration"] for r in rows_a if r["eval_nmac_per_episode"] != ""] == ["4"]  # 2 is before the start
    for key in weights_a:
        assert torch.equal(weights_a[key], weights_b[key])
    state = torch.load(tmp_path / "a" / "trainer_state.pt", weights_only=True)
    assert state["optimiser"]["param_groups"][0]["lr"] == pytest.approx(config.learning_rate_at(4))
