"""PPO-Lagrangian: the multiplier's projected ascent, the cost advantage (GAE over the
per-aircraft cost with per-aircraft done), the penalised advantage, the config's checks and a
smoke run that trains, logs the multiplier and resumes it."""

from __future__ import annotations

import csv
import json
import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from uas_sep_env.baselines.ppo import load_checkpoint

from uas_sep_env.apps.training import TrainConfig, train
from uas_sep_env.apps.training.lagrangian import (
    COST_ADVANTAGE,
    COST_TARGET,
    COST_VALUE,
    LagrangeMultiplier,
    cost_estimator,
    penalized_advantage,
)
from uas_sep_env.keys import ACTIVE_KEY, AGENT_DONE_KEY, AGENT_TERMINATED_KEY, COST_KEY, OBSERVATION_KEY


def test_multiplier_ascends_above_the_limit_and_is_projected_at_zero() -> None:
    lam = LagrangeMultiplier(cost_limit=2.0, init=0.0, lr=0.1)
    assert lam.update(5.0) == pytest.approx(0.3)  # 0 + 0.1 * (5 - 2)
    assert lam.update(4.0) == pytest.approx(0.5)
    assert lam.update(0.0) == pytest.approx(0.3)  # below the limit: descends
    assert lam.update(None) == pytest.approx(0.3)  # no episode ended: kept
    assert lam.update(math.nan) == pytest.approx(0.3)
    assert lam.update(-100.0) == 0.0  # projected onto lambda >= 0
    bounded = LagrangeMultiplier(cost_limit=0.0, init=1.0, lr=1.0, upper_bound=2.0)
    assert bounded.update(10.0) == 2.0
    restored = LagrangeMultiplier(cost_limit=0.0)
    restored.load_state_dict(bounded.state_dict())
    assert restored.value == 2.0


@pytest.mark.parametrize("kwargs", [{"cost_limit": -1.0}, {"cost_limit": 1.0, "lr": 0.0},
                                    {"cost_limit": 1.0, "init": -0.1},
                                    {"cost_limit": 1.0, "init": 2.0, "upper_bound": 1.0}])
def test_multiplier_rejects_bad_arguments(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        LagrangeMultiplier(**kwargs)


class _ConstantCritic(torch.nn.Module):
    def __init__(self, value: float) -> None:
        super().__init__()
        self.value = value

    def forward(self, observation: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
        return torch.full((*observation.shape[:-1], 1), self.value)


def _rollout(cost: torch.Tensor, done: torch.Tensor) -> TensorDict:
    """A ``(B=1, T, N)`` rollout with the given ``(T, N)`` costs and per-aircraft done."""
    t, n = cost.shape
    obs = torch.zeros(1, t, n, 3)
    active = torch.ones(1, t, n, 1, dtype=torch.bool)
    td = TensorDict({OBSERVATION_KEY: obs, ACTIVE_KEY: active,
                     "next": TensorDict({OBSERVATION_KEY: obs, ACTIVE_KEY: active,
                                         COST_KEY: cost.reshape(1, t, n, 1),
                                         AGENT_DONE_KEY: done.reshape(1, t, n, 1),
                                         AGENT_TERMINATED_KEY: done.reshape(1, t, n, 1),
                                         "done": torch.zeros(1, t, 1, dtype=torch.bool),
                                         "terminated": torch.zeros(1, t, 1, dtype=torch.bool)},
                                        batch_size=(1, t))}, batch_size=(1, t))
    return td


def test_cost_advantage_is_gae_of_the_cost_with_per_aircraft_done() -> None:
    gamma, lmbda = 0.9, 0.8
    cost = torch.tensor([[0.0, 0.0], [0.5, 0.0], [0.0, 0.0], [0.0, 0.5]])
    done = torch.zeros(4, 2, dtype=torch.bool)
    done[1, 0] = True  # aircraft 0 arrives at step 1: its trajectory ends there
    critic = TensorDictModule(_ConstantCritic(0.0), in_keys=[OBSERVATION_KEY, ACTIVE_KEY], out_keys=[COST_VALUE])
    td = cost_estimator(critic, gamma, lmbda)(_rollout(cost, done))
    adv = td.get(COST_ADVANTAGE).squeeze(-1)[0]
    # With a zero critic, the advantage is the (gamma * lambda)-discounted future cost,
    # cut at the aircraft's own done.
    gl = gamma * lmbda
    expected = torch.zeros(4, 2)
    for j in range(2):
        running = 0.0
        for k in reversed(range(4)):
            if done[k, j]:
                running = 0.0
            running = float(cost[k, j]) + gl * running
            expected[k, j] = running
    torch.testing.assert_close(adv, expected)
    torch.testing.assert_close(td.get(COST_TARGET).squeeze(-1)[0], expected)  # target = A + V, V = 0
    # A critic that predicts the future cost exactly leaves no advantage at the end.
    critic1 = TensorDictModule(_ConstantCritic(1.0), in_keys=[OBSERVATION_KEY, ACTIVE_KEY], out_keys=[COST_VALUE])
    td1 = cost_estimator(critic1, gamma, lmbda)(_rollout(cost, done))
    assert float(td1.get(COST_ADVANTAGE)[0, 1, 0, 0]) == pytest.approx(0.5 - 1.0)  # c + 0 (done) - V


def test_penalized_advantage() -> None:
    a_r = torch.tensor([[1.0], [2.0], [3.0], [6.0]])
    a_c = torch.tensor([[0.0], [0.0], [1.0], [3.0]])
    standard = (a_r - a_r.mean()) / (a_r.std() + 1e-8)
    torch.testing.assert_close(penalized_advantage(a_r, a_c, 0.0), standard)
    lam = 2.0
    expected = (standard - lam * (a_c - a_c.mean())) / (1 + lam)
    torch.testing.assert_close(penalized_advantage(a_r, a_c, lam), expected)
    # A large multiplier makes the objective the (negated, centred) cost advantage.
    torch.testing.assert_close(penalized_advantage(a_r, a_c, 1e6), -(a_c - a_c.mean()), atol=1e-4, rtol=0)


def test_config_checks() -> None:
    assert TrainConfig(cost_limit=0.5).cost_limit == 0.5
    with pytest.raises(ValueError, match="cost_limit"):
        TrainConfig(cost_limit=-1.0)
    with pytest.raises(ValueError, match="needs cost_limit"):
        TrainConfig(lagrangian_lr=0.1)
    with pytest.raises(ValueError, match="lagrangian_lr"):
        TrainConfig(cost_limit=1.0, lagrangian_lr=0.0)
    with pytest.raises(ValueError, match="below"):
        TrainConfig(cost_limit=1.0, lagrangian_multiplier_init=2.0, lagrangian_upper_bound=1.0)
    with pytest.raises(TypeError, match="unknown"):
        TrainConfig.from_dict({"cost_limt": 1.0})


def test_lagrangian_smoke_run_logs_the_multiplier_and_resumes(tiny_scenario, tmp_path) -> None:  # type: ignore[no-untyped-def]
    common = dict(num_envs=4, rollout_steps=150, eval_every=2, eval_episodes=1, final_eval_episodes=0,
                  confirm_candidates=0, minibatch_size=256, embed_dim=16, num_heads=2,
                  out_dir=str(tmp_path / "run"), progress=False, cost_limit=0.0, lagrangian_lr=0.5,
                  nmac_entry_penalty=0.0)
    train(TrainConfig(iterations=2, **common), scenario=tiny_scenario, eval_scenario=tiny_scenario)
    out = tmp_path / "run"
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert {"train_episode_cost", "lagrange_multiplier", "loss_cost_critic"} <= set(rows[0])
    assert all(float(r["loss_cost_critic"]) >= 0 for r in rows)
    lam = [float(r["lagrange_multiplier"]) for r in rows]
    costs = [float(r["train_episode_cost"]) for r in rows]
    # tiny episodes (600 s) end inside a 150-step rollout: the multiplier follows the measured cost
    expected, value = [], 0.0
    for c in costs:
        value = value if math.isnan(c) else max(0.0, value + 0.5 * c)
        expected.append(value)
    assert lam == pytest.approx(expected)
    assert not math.isnan(costs[-1]) and lam[-1] > 0  # so the resumed iteration trains with lambda > 0
    meta = load_checkpoint(out / "last.pt")[2]
    assert meta["lagrangian"] == {"cost_limit": 0.0, "multiplier": pytest.approx(lam[-1])}
    assert "cost_critic" in torch.load(out / "trainer_state.pt", weights_only=True)
    run = json.loads((out / "run.json").read_text())
    assert run["lagrangian"]["final_multiplier"] == pytest.approx(lam[-1])
    train(TrainConfig(iterations=3, **common), scenario=tiny_scenario, eval_scenario=tiny_scenario, resume=True)
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert len(rows) == 3
    c = float(rows[2]["train_episode_cost"])
    resumed = lam[-1] if math.isnan(c) else max(0.0, lam[-1] + 0.5 * c)
    assert float(rows[2]["lagrange_multiplier"]) == pytest.approx(resumed)
