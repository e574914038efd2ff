"""A short PPO smoke run on a tiny scenario writes every output; the config validates."""

from __future__ import annotations

import csv
import dataclasses
import json
import math

import pytest
import torch
from uas_sep_env.baselines.ppo import PPOPolicy

from uas_sep_env.apps.training import TrainConfig, train
from uas_sep_env.apps.training.ppo import _initial_networks, training_reward
from uas_sep_env.apps.training.shaping import MixedScenarios
from uas_sep_env.reward import StepOutcome


def _reject_nan(constant: str) -> None:
    raise ValueError(f"run.json holds {constant}, which is not strict JSON")


def test_smoke_run_writes_outputs(tiny_scenario, tmp_path) -> None:  # type: ignore[no-untyped-def]
    config = TrainConfig(
        num_envs=4,
        rollout_steps=16,
        iterations=4,
        eval_every=2,
        eval_episodes=2,
        final_eval_episodes=2,
        minibatch_size=64,
        embed_dim=16,
        num_heads=2,
        out_dir=str(tmp_path / "run"),
        progress=False,
    )
    result = train(config, scenario=tiny_scenario, eval_scenario=tiny_scenario)
    out = tmp_path / "run"
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert len(rows) == 4 and result.iterations == 4 and result.frames == 4 * 4 * 16
    assert all(float(r["loss_critic"]) >= 0 for r in rows)
    assert rows[1]["eval_nmac_per_episode"] != "" and rows[3]["eval_nmac_per_episode"] != ""
    run = json.loads((out / "run.json").read_text(), parse_constant=_reject_nan)
    assert run["config"]["num_envs"] == 4 and run["seed"] == 0 and run["frames"] == 256
    assert run["wall_time_s"] > 0 and run["final_evaluation"]["episodes"] == 2
    assert (out / "training_curve.png").stat().st_size > 0
    assert (out / "final_evaluation.csv").is_file()
    policy = PPOPolicy.load(result.best_checkpoint)
    assert policy.metadata["config"]["rollout_steps"] == 16
    PPOPolicy.load(result.last_checkpoint)


def test_training_does_not_touch_the_global_rng(tiny_scenario, tmp_path) -> None:  # type: ignore[no-untyped-def]
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    config = TrainConfig(
        num_envs=2,
        rollout_steps=8,
        iterations=1,
        eval_every=1,
        eval_episodes=1,
        final_eval_episodes=0,
        minibatch_size=32,
        embed_dim=8,
        num_heads=2,
        out_dir=str(tmp_path / "r"),
        progress=False,
    )
    train(config, scenario=tiny_scenario, eval_scenario=tiny_scenario)
    torch.testing.assert_close(torch.rand(3), expected)


def test_config_validation() -> None:
    with pytest.raises(ValueError):
        TrainConfig(num_envs=0)
    with pytest.raises(ValueError):
        TrainConfig(gamma=1.5)
    with pytest.raises(ValueError):
        TrainConfig(degradation_r=2.0)
    with pytest.raises(ValueError):
        TrainConfig(degradation_model="nope")
    with pytest.raises(TypeError, match="unknown"):
        TrainConfig.from_dict({"num_env": 3})
    assert TrainConfig.from_dict({"num_envs": 3}).num_envs == 3
    with pytest.raises(TypeError):
        train({"num_envs": 3})  # type: ignore[arg-type]


def test_mixed_scenarios() -> None:
    mixed = MixedScenarios(fixed_fraction=1.0)
    g = torch.Generator().manual_seed(0)
    assert mixed.sample(g) is mixed.scenario
    assert MixedScenarios(fixed_fraction=0.0).sample(g).name == "random"
    with pytest.raises(ValueError):
        MixedScenarios(fixed_fraction=1.5)


def test_training_reward_carries_the_config_terms() -> None:
    reward = training_reward(TrainConfig(nmac_entry_penalty=7.0, slow_flight_weight=0.5,
                                         fast_flight_weight=0.25))
    assert (reward.nmac_entry_penalty, reward.slow_flight_weight, reward.fast_flight_weight) == (
        7.0, 0.5, 0.25)
    with pytest.raises(ValueError, match="nmac_entry_penalty"):
        TrainConfig(nmac_entry_penalty=-1.0)
    default = training_reward(TrainConfig())
    assert (default.conflict_penalty, default.conflict_radius_m) == (0.1, 300.0)  # SeparationReward's own
    ramp = training_reward(TrainConfig(conflict_penalty=1.0, conflict_radius_m=400.0))
    assert (ramp.conflict_penalty, ramp.conflict_radius_m) == (1.0, 400.0)
    outcome = StepOutcome.empty(1, 2)
    outcome = dataclasses.replace(outcome, nearest_separation_m=torch.tensor([[250.0, 500.0]]))
    assert torch.allclose(ramp(outcome), torch.tensor([[-0.5, 0.0]]))  # halfway down the 100-400 m ramp
    with pytest.raises(ValueError, match="conflict_penalty"):
        TrainConfig(conflict_penalty=-0.1)
    for radius in (100.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="conflict_radius_m"):
            TrainConfig(conflict_radius_m=radius)
    with pytest.raises(TypeError, match="conflict_radius_m"):
        TrainConfig(conflict_radius_m=True)
    with pytest.raises(ValueError, match="init_checkpoint"):
        TrainConfig(init_checkpoint="")


def test_warm_start_loads_the_checkpoint_weights(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from uas_sep_env.baselines.ppo import make_networks, save_checkpoint

    from uas_sep_env.layout import ObservationLayout

    layout = ObservationLayout()
    actor, critic = make_networks(layout, embed_dim=16, num_heads=2)
    with torch.no_grad():
        actor.head[-1].bias.copy_(torch.tensor([0.5, -0.25, 0.125]))
    path = save_checkpoint(tmp_path / "start.pt", actor, critic)
    config = TrainConfig(embed_dim=16, num_heads=2, init_checkpoint=str(path))
    warm_actor, warm_critic = _initial_networks(config, layout)
    for a, b in zip(actor.state_dict().values(), warm_actor.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    for a, b in zip(critic.state_dict().values(), warm_critic.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    assert warm_actor.training and warm_critic.training
    with pytest.raises(ValueError, match="embed_dim"):
        _initial_networks(TrainConfig(init_checkpoint=str(path)), layout)
    save_checkpoint(tmp_path / "actor_only.pt", actor)
    with pytest.raises(ValueError, match="critic"):
        _initial_networks(
            TrainConfig(embed_dim=16, num_heads=2, init_checkpoint=str(tmp_path / "actor_only.pt")),
            layout,
        )
