"""UASSep-v0: Gymnasium API compliance, registration, rendering, bad input."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import uas_sep_env  # noqa: F401
from uas_sep_env.adapters.envs.gym_env import UASSepEnv


@pytest.mark.parametrize("env_id", ["UASSep-v0", "uas_sep_env:UASSep-v0"])
def test_make_and_check_env(env_id: str) -> None:
    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("mode", ["rgb_array", "human"])
def test_render_modes(mode: str) -> None:
    env = gym.make("UASSep-v0", render_mode=mode)
    env.reset(seed=0)
    for _ in range(5):
        env.step(env.action_space.sample())
    frame = env.render()
    if mode == "rgb_array":
        assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
        assert frame.std() > 0
    env.close()


def test_bad_render_mode() -> None:
    with pytest.raises(ValueError, match="render_mode"):
        UASSepEnv(render_mode="ascii")


def test_observation_and_info_contract() -> None:
    env = UASSepEnv()
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    for _ in range(300):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
        assert reward == pytest.approx(float(info["agent_rewards"].sum()), abs=1e-4)
        assert (obs["observation"][obs["active"] == 0] == 0).all()
        assert np.array_equal(obs["active"].astype(bool), info["active"])
        assert info["nmac_pairs"].shape[1] == 2
    assert info["positions_m"].shape == (65, 2)


def test_same_seed_same_episode_and_wrapper_free_rng() -> None:
    a, b = UASSepEnv(), UASSepEnv()
    oa, _ = a.reset(seed=42)
    ob, _ = b.reset(seed=42)
    rng = np.random.default_rng(0)
    for _ in range(200):
        act = rng.integers(0, 3, 65)
        oa, ra, *_ = a.step(act)
        ob, rb, *_ = b.step(act)
        assert np.array_equal(oa["observation"], ob["observation"]) and ra == rb


def test_episode_end_reports_stats() -> None:
    env = UASSepEnv()
    env.reset(seed=0)
    hold = np.ones(65, dtype=np.int64)
    while True:
        _, _, terminated, truncated, info = env.step(hold)
        if terminated or truncated:
            break
    assert terminated and info["episode_stats"]["flights_completed"] == 65
    assert info["episode_stats"]["nmac_count"] == info["nmac_count"] > 0


@pytest.mark.parametrize(
    ("action", "error", "match"),
    [
        (np.ones(65, dtype=np.float32), TypeError, "integer codes"),
        (np.ones(64, dtype=np.int64), ValueError, "shape"),
        (np.full(65, 3, dtype=np.int64), ValueError, r"\{0, 1, 2\}"),
        (np.full(65, -1, dtype=np.int64), ValueError, r"\{0, 1, 2\}"),
        (np.full(65, np.nan), ValueError, "NaN"),
        (np.ones(65, dtype=bool), TypeError, "integer codes"),
        (np.full(65, -128, dtype=np.int8), ValueError, r"\{0, 1, 2\}"),
        (np.full(65, 3, dtype=np.uint8), ValueError, r"\{0, 1, 2\}"),
        (np.full(65, 2**40, dtype=np.int64), ValueError, r"\{0, 1, 2\}"),
    ],
)
def test_bad_actions(action, error, match) -> None:  # type: ignore[no-untyped-def]
    env = UASSepEnv()
    env.reset(seed=0)
    with pytest.raises(error, match=match):
        env.step(action)


def _codes_as(form: str, codes: np.ndarray):  # type: ignore[no-untyped-def]
    if form == "read-only":
        codes = codes.copy()
        codes.flags.writeable = False
        return codes
    if form == "strided":
        wide = np.zeros(2 * codes.size, dtype=np.int64)
        wide[::2] = codes
        return wide[::2]
    return {"int64": codes, "int8": codes.astype(np.int8), "uint16": codes.astype(np.uint16),
            "list": codes.tolist(), "tensor": torch.from_numpy(codes.copy())}[form]


@pytest.mark.parametrize("form", ["read-only", "strided", "int8", "uint16", "list", "tensor"])
def test_every_form_of_valid_codes_steps_alike(form: str) -> None:
    def run(form: str) -> list[np.ndarray]:
        env = UASSepEnv()
        env.reset(seed=2)
        rng = np.random.default_rng(0)
        out = []
        for _ in range(80):
            codes = rng.integers(0, 3, 65)
            action = _codes_as(form, codes)
            with warnings.catch_warnings():
                warnings.simplefilter("error")  # e.g. torch's warning on read-only arrays
                obs, reward, *_ = env.step(action)
            if isinstance(action, np.ndarray) and action.flags.writeable:
                action[:] = 0  # the env keeps nothing of the caller's array
            out += [obs["observation"], np.array([reward])]
        return out

    for x, y in zip(run("int64"), run(form), strict=True):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize(
    ("kwargs", "error"),
    [({"sensing_range_m": -5.0}, ValueError), ({"sensing_range_m": float("nan")}, ValueError),
     ({"num_intruders": 0}, ValueError), ({"num_intruders": 2.5}, TypeError),
     ({"scenario": "no/such/file.toml"}, FileNotFoundError), ({"scenario": 42}, TypeError)],
)
def test_bad_constructor_arguments(kwargs, error) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(error):
        UASSepEnv(**kwargs)


def test_scenario_file_argument(tmp_path) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "two.toml"
    path.write_text('name = "two"\nspawn_window_s = 60\ntime_limit_s = 500\n'
                    '[[routes]]\nname = "a"\nwaypoints = [[0, 0], [2000, 0]]\nflights = 2\n'
                    '[[routes]]\nname = "b"\nwaypoints = [[1000, -1000], [1000, 1000]]\nflights = 1\n')
    env = gym.make("UASSep-v0", scenario=str(path))
    obs, _ = env.reset(seed=0)
    assert obs["observation"].shape[0] == 3


def test_vector_env_matches_single_envs() -> None:
    venv = gym.make_vec("UASSep-v0", num_envs=3, vectorization_mode="vector_entry_point")
    singles = [UASSepEnv() for _ in range(3)]
    vo, _ = venv.reset(seed=5)
    for b, e in enumerate(singles):
        e.reset(seed=5 + b)
    rng = np.random.default_rng(0)
    for _ in range(100):
        acts = rng.integers(0, 3, (3, 65))
        vo, vr, *_ = venv.step(acts)
        for b, e in enumerate(singles):
            o, r, *_ = e.step(acts[b])
            assert np.array_equal(vo["observation"][b], o["observation"])
            assert vr[b] == pytest.approx(r, abs=1e-4)
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.ones((2, 65), dtype=np.int64))


def test_vector_env_autoresets_next_step() -> None:
    from uas_sep_env.scenario import Route, Scenario

    s = Scenario("short", (Route("r", ((0, 0), (100, 0)), 1),), spawn_window_s=1.0, time_limit_s=50)
    venv = gym.make_vec("UASSep-v0", num_envs=2, vectorization_mode="vector_entry_point", scenario=s)
    venv.reset(seed=0)
    hold = np.ones((2, 1), dtype=np.int64)
    ends = []
    for _ in range(12):
        _, _, term, _, info = venv.step(hold)
        ends.append(term.copy())
        if term.any():
            assert info["_episode_stats"].all() and (info["episode_stats"]["flights_completed"] == 1).all()
    # 100 m at 20 m/s: arrival on step 5, then one autoreset step, then 5 more.
    assert [bool(e.all()) for e in ends].count(True) == 2
    assert ends[4].all() and ends[10].all()
