"""Truth out of the policy's view, intruder ids, episode metrics that survive auto-reset,
seeds and finished episodes."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from torchrl.collectors import Collector

import uas_sep_env  # noqa: F401
from uas_sep_env import UASSepTorchEnv
from uas_sep_env.keys import EPISODE_END_KEYS, INTRUDER_IDS_KEY, OBSERVATION_KEY
from uas_sep_env.scenario import Route, Scenario

SHORT = Scenario(name="short", routes=(Route("we", ((-600.0, 0.0), (600.0, 0.0)), 2),
                                      Route("sn", ((0.0, -600.0), (0.0, 600.0)), 2)),
                 spawn_window_s=30.0, min_spawn_spacing_m=150.0, time_limit_s=200)


def test_policy_inputs_are_only_observation_and_active() -> None:
    env = UASSepTorchEnv(num_envs=2)
    agents = env.observation_spec["agents"].clone()
    del agents["info"]
    assert set(agents.keys()) == {"observation", "active"}
    assert {"done", "terminated", "nmac", "intruder_ids", "nearest_separation_m"} <= \
        set(env.observation_spec["agents", "info"].keys())
    assert set(env.reward_spec["agents"].keys()) == {"reward", "cost"}


def test_intruder_ids_name_the_aircraft_in_each_slot() -> None:
    env = gym.make("UASSep-v0")
    obs, info = env.reset(seed=3)
    layout = env.unwrapped.layout
    for _ in range(400):
        obs, *_, info = env.step(np.ones(65, dtype=np.int64))
    ids, positions = info["intruder_ids"], info["positions_m"]
    valid = np.stack([obs["observation"][:, layout.intruder_column(k, "valid")]
                      for k in range(layout.num_intruders)], -1) == 1
    assert np.array_equal(ids >= 0, valid) and valid.sum() > 20
    for i, k in zip(*np.nonzero(valid), strict=True):
        rel = obs["observation"][i, [layout.intruder_column(k, "rel_east"), layout.intruder_column(k, "rel_north")]]
        assert np.allclose(rel, positions[ids[i, k]] - positions[i], atol=1e-2)
    tenv = UASSepTorchEnv(num_envs=1, seed=3)
    rollout = tenv.rollout(400, lambda td: td.set(("agents", "action"), torch.ones(1, 65, dtype=torch.long)),
                           break_when_any_done=False)
    assert np.array_equal(rollout[("next", *INTRUDER_IDS_KEY)][0, -1].numpy(), ids)


def test_episode_metrics_survive_a_collector_auto_reset() -> None:
    env = UASSepTorchEnv(num_envs=2, scenario=SHORT, seed=0)
    collector = Collector(env, None, frames_per_batch=2 * 150, total_frames=2 * 300)
    ended = []
    for batch in collector:
        done = batch["next", "done"].squeeze(-1)
        info = batch["next", "info"]
        for key in EPISODE_END_KEYS:
            assert torch.isnan(info[key][~done]).all()
            assert torch.isfinite(info[key][done]).all()
        ended.extend(info["completed_fraction"][done].tolist())
    collector.shutdown()
    assert ended and all(0.0 < c <= 1.0 for c in ended)


def test_stepping_a_finished_gym_episode_raises() -> None:
    env = gym.make("UASSep-v0", scenario=SHORT)
    env.reset(seed=0)
    while True:
        *_, terminated, truncated, info = env.step(np.ones(4, dtype=np.int64))
        if terminated or truncated:
            break
    stats = dict(info["episode_stats"])
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.ones(4, dtype=np.int64))
    assert env.unwrapped.airspace.episode_stats()["nmac_count"].item() == stats["nmac_count"]
    env.reset()
    env.step(np.ones(4, dtype=np.int64))


def test_positions_of_slots_not_flying_are_zero() -> None:
    env = gym.make("UASSep-v0", scenario=SHORT)
    env.reset(seed=0)
    for _ in range(400):
        *_, terminated, truncated, info = env.step(np.ones(4, dtype=np.int64))
        assert (info["positions_m"][~info["active"]] == 0).all()
        if terminated or truncated:
            break
    _, info = env.reset(seed=1)
    assert (info["positions_m"][~info["active"]] == 0).all()


@pytest.mark.parametrize("seed", [2**32, 2**63, -1])
def test_seeds_outside_the_generator_range_raise(seed: int) -> None:
    with pytest.raises(ValueError, match="2\\*\\*32"):
        gym.make("UASSep-v0").reset(seed=seed)
    with pytest.raises(ValueError, match="2\\*\\*32"):
        UASSepTorchEnv(num_envs=2, seed=seed)
    with pytest.raises(ValueError, match="2\\*\\*32"):
        gym.make_vec("UASSep-v0", num_envs=2, vectorization_mode="vector_entry_point").reset(seed=seed)


def test_large_seeds_do_not_alias() -> None:
    def first(seed: int) -> np.ndarray:
        env = gym.make("UASSep-v0")
        env.reset(seed=seed)
        for _ in range(120):
            obs, *_ = env.step(np.ones(65, dtype=np.int64))
        return obs["observation"]

    assert not np.array_equal(first(2**32 - 1), first(2**31 - 1))
    assert np.array_equal(first(2**32 - 1), first(2**32 - 1))
    with pytest.raises(TypeError):
        gym.make("UASSep-v0").reset(seed=1.5)  # type: ignore[arg-type]
    assert OBSERVATION_KEY == ("agents", "observation")


def test_partial_reset_seeds_are_honoured_before_any_full_reset() -> None:
    from gymnasium.vector import AutoresetMode

    from uas_sep_env.adapters.envs.vector_env import UASSepVectorEnv

    envs = UASSepVectorEnv(2, scenario=SHORT, autoreset_mode=AutoresetMode.DISABLED)
    envs.reset(seed=[5, 6], options={"reset_mask": np.array([True, True])})
    hold = np.ones((2, 4), dtype=np.int64)
    for _ in range(60):
        obs, *_ = envs.step(hold)
    single = gym.make("UASSep-v0", scenario=SHORT)
    for b, s in enumerate((5, 6)):
        single.reset(seed=s)
        for _ in range(60):
            alone, *_ = single.step(hold[b])
        assert np.array_equal(obs["observation"][b], alone["observation"])
    with pytest.raises(ValueError, match="reset_mask"):
        envs.reset(options={"reset_mask": np.array([False, False])})


def test_vector_env_reports_arrived_and_acted_as_the_single_env() -> None:
    """Sub-env ``b`` of the vector env reports the ``acted`` / ``arrived`` of ``UASSep-v0``
    seeded ``seed + b``, step by step; a step that autoresets a sub-env reports none."""
    from uas_sep_env.adapters.envs.vector_env import UASSepVectorEnv

    envs = UASSepVectorEnv(3, scenario=SHORT)
    singles = [gym.make("UASSep-v0", scenario=SHORT) for _ in range(3)]
    _, vinfo = envs.reset(seed=7)
    for b, single in enumerate(singles):
        _, info = single.reset(seed=7 + b)
        for key in ("active", "acted", "arrived"):
            assert vinfo[key].dtype == np.bool_ and vinfo[key].shape == (3, 4)
            np.testing.assert_array_equal(vinfo[key][b], info[key])
    rng = np.random.default_rng(0)
    live = [True] * 3
    arrivals = acted = 0
    for _ in range(250):
        codes = rng.integers(0, 3, size=(3, 4))
        resetting = envs.autoreset_pending
        _, _, terminated, truncated, vinfo = envs.step(codes)
        for b, single in enumerate(singles):
            if resetting[b]:  # the autoreset step: no aircraft flew
                assert not vinfo["acted"][b].any() and not vinfo["arrived"][b].any()
                live[b] = False
                continue
            if not live[b]:
                continue
            _, _, term, trunc, info = single.step(codes[b])
            np.testing.assert_array_equal(vinfo["acted"][b], info["acted"])
            np.testing.assert_array_equal(vinfo["arrived"][b], info["arrived"])
            np.testing.assert_array_equal(vinfo["active"][b], info["active"])
            assert (terminated[b], truncated[b]) == (term, trunc)
            arrivals += int(info["arrived"].sum())
            acted += int(info["acted"].sum())
        assert not (vinfo["arrived"] & ~vinfo["acted"]).any()  # only a flying aircraft arrives
    assert arrivals == 3 * 4 and acted > 100 and not any(live)  # every flight arrived, episodes ended


def test_end_metrics_of_rows_kept_stepping_after_their_end() -> None:
    """Rows stepped on after their episode ended (no reset, as the episode runner does)
    report, every step, exactly the end metrics the simulator gives for them then: frozen
    rows (every flight arrived) and truncated rows whose aircraft still fly alike; NaN for
    rows still in their episode; a partial reset starts the row over."""
    truncating = Scenario(name="cut", routes=SHORT.routes, spawn_window_s=30.0, min_spawn_spacing_m=150.0,
                          time_limit_s=60)
    for scenario in (SHORT, truncating):
        env = UASSepTorchEnv(num_envs=3, scenario=scenario, seed=4)
        rng = torch.Generator().manual_seed(0)
        td = env.reset()
        ended_steps = 0
        for step in range(260):
            td.set(("agents", "action"), torch.randint(0, 3, (3, 4), generator=rng))
            td = env.step(td)
            info, done = td["next", "info"], td["next", "done"].reshape(3)
            ended_steps += int(done.sum())
            stats = env.airspace.episode_stats()
            completed = stats["flights_completed"].float() / stats["flights_total"].float()
            expected = {"mean_min_separation_m": stats["mean_min_separation_m"], "completed_fraction": completed,
                        "mean_delay_s": stats["mean_delay_s"], "mean_delay_fraction": stats["mean_delay_fraction"]}
            for key, value in expected.items():
                assert torch.isnan(info[key][~done]).all()
                assert torch.equal(info[key][done], value[done].to(info[key].dtype)), (key, step)
            if step == 200:  # row 0 starts over; the others keep stepping
                td = env.reset(td["next"].clone().set("_reset", torch.tensor([[True], [False], [False]])))
            else:
                td = td["next"]
        assert ended_steps > 100
