"""GNSSDegradation: the wrapper applies the filters' math, owns its generator, validates."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from uas_sep_env.wrappers import GNSSDegradation
from wrapper_cases import actions, base_env

from uas_sep_env.filters import adversarial_observation


def run(env: gym.Env, steps: int, seed: int) -> list[dict]:
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for action in actions(env.unwrapped.n_flights, steps):
        obs, *_ = env.step(action)
        out.append(obs)
    return out


@pytest.mark.parametrize("adversary", ["hide_danger", "show_danger"])
def test_matches_the_math_on_the_true_observation(adversary: str) -> None:
    truth = run(base_env(), 40, seed=5)
    degraded = run(GNSSDegradation(base_env(), R=0.4, adversary=adversary), 40, seed=5)
    layout = base_env().unwrapped.layout
    changed = 0
    for s, o in zip(truth, degraded, strict=True):
        rows = torch.from_numpy(s["observation"])
        expected = adversarial_observation(layout, rows, 0.4, adversary=adversary,
                                           active=torch.from_numpy(s["active"].astype(bool)))
        assert np.array_equal(o["observation"], expected.numpy())
        assert np.array_equal(o["active"], s["active"])
        changed += int((o["observation"] != s["observation"]).any())
    assert changed > 10


def test_streams_follow_the_reset_seed_and_leave_the_env_generator_alone() -> None:
    a = run(GNSSDegradation(base_env(), R=0.5, model="uniform"), 30, seed=1)
    b = run(GNSSDegradation(base_env(), R=0.5, model="uniform"), 30, seed=1)
    c = run(GNSSDegradation(base_env(), R=0.5, model="uniform"), 30, seed=2)
    assert all(np.array_equal(x["observation"], y["observation"]) for x, y in zip(a, b, strict=True))
    assert not all(np.array_equal(x["observation"], y["observation"])
                   for x, y in zip(a, c[: len(a)], strict=True))
    env = GNSSDegradation(base_env(), R=0.5, model="contamination")
    env.reset(seed=4)
    state = env.unwrapped.np_random.bit_generator.state
    for action in actions(env.unwrapped.n_flights, 30):
        env.step(action)
    assert env.unwrapped.np_random.bit_generator.state == state


def test_reset_without_seed_draws_a_new_episode_stream() -> None:
    env = GNSSDegradation(base_env(), R=0.5, model="uniform")
    first, _ = env.reset(seed=0)
    again, _ = env.reset(seed=0)
    assert np.array_equal(first["observation"], again["observation"])
    for action in actions(env.unwrapped.n_flights, 20):
        env.step(action)
    before = env.unwrapped.airspace.episode_keys().clone()
    env.reset()
    assert not torch.equal(env.unwrapped.airspace.episode_keys(), before)


def test_R_zero_is_identity() -> None:
    truth = run(base_env(), 30, seed=9)
    same = run(GNSSDegradation(base_env(), R=0.0, model="uniform"), 30, seed=9)
    assert all(np.array_equal(x["observation"], y["observation"]) for x, y in zip(truth, same, strict=True))


@pytest.mark.parametrize(("kwargs", "error"), [
    ({"R": -0.01}, ValueError), ({"R": 1.01}, ValueError), ({"R": "high"}, TypeError),
    ({"R": 0.5, "bounds": {"kappa_pos_m": -1.0}}, ValueError),
    ({"R": 0.5, "bounds": {"kappa_speed_mps": -0.1}}, ValueError),
    ({"R": 0.5, "bounds": "60 m"}, TypeError), ({"R": 0.5, "not_a_parameter": 1}, TypeError),
    ({"R": 0.5, "model": "gauss"}, ValueError), ({"R": 0.5, "adversary": "none"}, ValueError),
    ({"R": 0.5, "alpha_s": 0.0}, ValueError),
])
def test_bad_arguments(kwargs: dict, error: type) -> None:
    with pytest.raises(error):
        GNSSDegradation(base_env(), **kwargs)


def test_rejects_other_envs() -> None:
    with pytest.raises(TypeError, match="UASSep-v0"):
        GNSSDegradation(gym.make("CartPole-v1"), R=0.5)
    with pytest.raises(TypeError):
        GNSSDegradation(gym.wrappers.FlattenObservation(base_env()), R=0.5)
