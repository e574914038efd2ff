"""The learner's one-pass state values give TorchRL's GAE, resets inside the batch included."""

from __future__ import annotations

import torch
from torchrl.collectors import Collector
from uas_sep_env.baselines.ppo import make_networks

from uas_sep_env.apps.training import TrainConfig
from uas_sep_env.apps.training.learner import ADVANTAGE, TARGET, advantages, make_models
from uas_sep_env.apps.training.ppo import make_env
from uas_sep_env.scenario import Route, Scenario


def _truncating_scenario() -> Scenario:
    """Two crossing 2 km routes whose episodes hit a 60 s time limit with aircraft in the air
    (a truncated row bootstraps from its last next state, which the shift must not replace
    by the reset state)."""
    return Scenario(name="truncating", routes=(Route("we", ((-1000.0, 0.0), (1000.0, 0.0)), 3),
                                               Route("sn", ((0.0, -1000.0), (0.0, 1000.0)), 3)),
                    spawn_window_s=40.0, min_spawn_spacing_m=150.0, time_limit_s=60)


def test_one_pass_values_give_torchrl_gae() -> None:
    config = TrainConfig(num_envs=2, rollout_steps=200, embed_dim=16, num_heads=2, progress=False)
    torch.manual_seed(0)
    env, _ = make_env(config, _truncating_scenario())
    actor_net, critic_net = make_networks(env.base_env.layout, 16, 2)
    models = make_models(config, actor_net, critic_net)
    collector = Collector(env, models.actor, frames_per_batch=400, total_frames=400)
    data = next(iter(collector))
    collector.shutdown()
    truncated = data.get(("next", "truncated")).squeeze(-1)
    assert bool(truncated[:, :-1].any())  # rows were cut off inside the batch: the shift must skip them
    reference = data.clone()
    loss = models.loss
    with torch.no_grad():
        loss.value_estimator(reference, params=loss.critic_network_params,
                             target_params=loss.target_critic_network_params)
    advantages(models, data)
    active = data.get(("agents", "active"))
    for key in (ADVANTAGE, TARGET):
        ours, theirs = data.get(key)[active], reference.get(key)[active]
        assert ours.numel() > 1000
        torch.testing.assert_close(ours, theirs, rtol=1e-5, atol=1e-5)
