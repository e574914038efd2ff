"""The safety cost through every adapter (UASSep-v0, the vector env, TorchRL, SB3, PettingZoo,
the Safety-Gymnasium step): per step the per-aircraft costs are half an NMAC start each and
sum to the team cost; over an episode the team cost is the NMAC count; zero in traffic with
no NMAC; a custom ``cost_fn`` reaches every adapter the same way the reward_fn does."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import uas_sep_env  # noqa: F401
from uas_sep_env import UASSepTorchEnv
from uas_sep_env.adapters.pettingzoo import UASSepParallelEnv
from uas_sep_env.adapters.sb3 import make_vec_env
from uas_sep_env.cost import NMACCost
from uas_sep_env.scenario import Route, Scenario

# Two parallel routes 3 km apart: never an NMAC.
QUIET = Scenario(name="quiet", routes=(Route("a", ((-1500.0, 0.0), (1500.0, 0.0)), 2),
                                       Route("b", ((-1500.0, 3000.0), (1500.0, 3000.0)), 2)),
                 spawn_window_s=40.0, min_spawn_spacing_m=150.0, time_limit_s=600)
PROXIMITY = NMACCost(nmac_cost=1.0, proximity_radius_m=300.0, proximity_cost=0.25)


def _hold(n: int, rows: int | None = None) -> np.ndarray:
    return np.ones(n if rows is None else (rows, n), dtype=np.int64)


def _gym_costs(steps: int, **kwargs) -> tuple[list[float], list[np.ndarray], dict]:  # type: ignore[no-untyped-def]
    """Team and per-aircraft costs of ``UASSep-v0`` seed 0 under hold speed (``steps`` or to the end)."""
    env = gym.make("UASSep-v0", **kwargs)
    env.reset(seed=0)
    team, agents, info = [], [], {}
    for _ in range(steps):
        *_, terminated, truncated, info = env.step(_hold(env.action_space.shape[0]))
        team.append(info["cost"])
        agents.append(info["agent_costs"].copy())
        if terminated or truncated:
            break
    return team, agents, info


def test_pettingzoo_and_sb3_costs_equal_the_nmac_starts() -> None:
    team, agents, info = _gym_costs(10_000)
    assert sum(team) == info["episode_stats"]["nmac_count"] > 5
    # PettingZoo: per-agent infos[agent]["cost"], summed over the agents, is the team cost.
    pz = UASSepParallelEnv(fixed_agents=True)
    pz.reset(seed=0)
    for t in range(len(team)):
        _, _, terminations, truncations, infos = pz.step({a: 1 for a in pz.agents})
        # The step's agents (fixed mode: every slot whose aircraft had not arrived); others cost 0.
        per = np.array([infos[a]["cost"] if a in infos else 0.0 for a in pz.possible_agents])
        np.testing.assert_allclose(per, agents[t])
        assert per.sum() == pytest.approx(team[t])
        assert set(np.unique(per)) <= {0.0, 0.5, 1.0, 1.5, 2.0}
    assert all(terminations.values()) or all(truncations.values())
    # SB3: per-step infos[i]["cost"] / ["agent_costs"], and the episode's Monitor-style cost.
    venv = make_vec_env(2, seed=0)
    venv.reset()
    for t in range(len(team)):
        _, _, dones, infos = venv.step(_hold(65, 2))
        assert infos[0]["cost"] == pytest.approx(team[t])
        np.testing.assert_allclose(infos[0]["agent_costs"], agents[t])
        assert infos[1]["cost"] == pytest.approx(float(np.sum(infos[1]["agent_costs"])))
    assert dones[0] and infos[0]["episode"]["cost"] == pytest.approx(sum(team))
    assert infos[0]["episode"]["nmac_count"] == info["episode_stats"]["nmac_count"]


def test_no_nmac_no_cost_in_every_adapter() -> None:
    team, agents, info = _gym_costs(10_000, scenario=QUIET)
    assert info["episode_stats"]["nmac_count"] == 0 and not any(team) and not np.any(agents)
    venv = gym.make_vec("UASSep-v0", num_envs=2, vectorization_mode="vector_entry_point", scenario=QUIET)
    venv.reset(seed=0)
    tr = UASSepTorchEnv(num_envs=2, scenario=QUIET, seed=0)
    td = tr.reset()
    pz = UASSepParallelEnv(scenario=QUIET)
    pz.reset(seed=0)
    for _ in range(len(team)):
        *_, vinfo = venv.step(_hold(len(agents[0]), 2))
        assert not vinfo["cost"].any() and not vinfo["agent_costs"].any()
        td = tr.step(td.set(("agents", "action"), torch.ones(2, len(agents[0]), dtype=torch.long)))
        assert not td["next", "agents", "cost"].any()
        td = td["next"]
        if pz.agents:
            *_, infos = pz.step({a: 1 for a in pz.agents})
            assert all(i["cost"] == 0.0 for i in infos.values())


def test_custom_cost_fn_reaches_every_adapter() -> None:
    steps = 400
    team, agents, _ = _gym_costs(steps, cost_fn=PROXIMITY)
    assert sum(team) > 0 and any(0 < c % 0.5 for c in team)  # the proximity term shows
    venv = gym.make_vec("UASSep-v0", num_envs=1, vectorization_mode="vector_entry_point", cost_fn=PROXIMITY)
    venv.reset(seed=0)
    tr = UASSepTorchEnv(num_envs=1, seed=0, cost_fn=PROXIMITY)
    td = tr.reset()
    pz = UASSepParallelEnv(fixed_agents=True, cost_fn=PROXIMITY)
    pz.reset(seed=0)
    sb = make_vec_env(1, seed=0, cost_fn=PROXIMITY)
    sb.reset()
    n = len(agents[0])
    for t in range(steps):
        *_, vinfo = venv.step(_hold(n, 1))
        np.testing.assert_allclose(vinfo["agent_costs"][0], agents[t])
        td = tr.step(td.set(("agents", "action"), torch.ones(1, n, dtype=torch.long)))
        np.testing.assert_allclose(td["next", "agents", "cost"][0, :, 0].numpy(), agents[t], atol=1e-6)
        td = td["next"]
        *_, infos = pz.step({a: 1 for a in pz.agents})
        assert sum(i["cost"] for i in infos.values()) == pytest.approx(team[t])
        *_, sinfos = sb.step(_hold(n, 1))
        assert sinfos[0]["cost"] == pytest.approx(team[t])
