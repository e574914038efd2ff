"""UASSepTorchEnv: TorchRL spec compliance, seeding, partial resets, parity with UASSep-v0."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from uas_sep_env.adapters.envs.gym_env import UASSepEnv
from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("num_envs", [1, 4])
def test_check_env_specs(device: str, num_envs: int) -> None:
    env = UASSepTorchEnv(num_envs=num_envs, device=device, seed=0)
    check_env_specs(env)
    td = env.rollout(20)
    assert td["agents", "observation"].shape == (num_envs, 20, 65, env.layout.size)
    assert td.device.type == device


def test_seeding_is_deterministic() -> None:
    a, b = UASSepTorchEnv(num_envs=2, seed=3), UASSepTorchEnv(num_envs=2, seed=3)
    torch.manual_seed(0)
    ta = a.rollout(60, break_when_any_done=False)
    torch.manual_seed(0)
    tb = b.rollout(60, break_when_any_done=False)
    assert torch.equal(ta["next", "agents", "observation"], tb["next", "agents", "observation"])


def test_matches_gymnasium_env_with_one_row() -> None:
    tenv = UASSepTorchEnv(num_envs=1, seed=9)
    genv = UASSepEnv()
    td = tenv.reset()
    obs, _ = genv.reset(seed=9)
    rng = np.random.default_rng(1)
    for _ in range(200):
        assert np.array_equal(td["agents", "observation"][0].numpy(), obs["observation"])
        act = rng.integers(0, 3, 65)
        td["agents", "action"] = torch.as_tensor(act).unsqueeze(0)
        td = tenv.step(td)
        obs, reward, *_ = genv.step(act)
        assert float(td["next", "agents", "reward"].sum()) == pytest.approx(reward, abs=1e-4)
        td = td["next"]


def test_partial_reset_restarts_selected_rows_only() -> None:
    env = UASSepTorchEnv(num_envs=3, seed=0)
    td = env.reset()
    for _ in range(30):
        td["agents", "action"] = torch.ones(3, 65, dtype=torch.long)
        td = env.step(td)["next"]
    assert td["info", "time_s"].tolist() == [30.0, 30.0, 30.0]
    # As collectors do: the current tensordict carries a "_reset" mask.
    td.set("_reset", torch.tensor([[False], [True], [False]]))
    out = env.reset(td)
    assert env.airspace.time_s.tolist() == [30.0, 0.0, 30.0]
    assert out["info", "time_s"].tolist() == [30.0, 0.0, 30.0]
    assert torch.equal(out["agents", "observation"][0], td["agents", "observation"][0])


def test_agent_flags_and_loss_mask() -> None:
    env = UASSepTorchEnv(num_envs=2, seed=1)
    td = env.rollout(700, break_when_any_done=False)
    active = td["agents", "active"]
    reward = td["next", "agents", "reward"]
    assert (reward[~active] == 0).all(), "aircraft that did not act get no reward"
    arrived = td["next", "agents", "info", "terminated"]
    assert arrived.any(), "some aircraft arrive within 700 s"
    assert (active[arrived]).all(), "only flying aircraft can arrive"
    assert not td["next", "agents", "active"][arrived].any()


@pytest.mark.parametrize(
    ("action", "error"),
    [(torch.ones(2, 65), TypeError), (torch.ones(2, 64, dtype=torch.long), ValueError),
     (torch.full((2, 65), 3, dtype=torch.long), ValueError)],
)
def test_bad_actions(action, error) -> None:  # type: ignore[no-untyped-def]
    env = UASSepTorchEnv(num_envs=2, seed=0)
    td = env.reset()
    td.set(("agents", "action"), action, inplace=False) if action.shape == (2, 65) else None
    if action.shape != (2, 65):
        with pytest.raises(error):
            env._step(TensorDict({"agents": TensorDict({"action": action}, batch_size=[2])}, batch_size=[2]))
        return
    with pytest.raises(error):
        env._step(td)


def test_render_frames_for_video_loggers(tiny_scenario) -> None:  # type: ignore[no-untyped-def]
    pytest.importorskip("matplotlib")
    env = UASSepTorchEnv(num_envs=2, scenario=tiny_scenario, seed=0)
    td = env.reset()
    first = env.render()
    for _ in range(40):
        td["agents", "action"] = torch.ones(2, env.n_flights, dtype=torch.long)
        td = env.step(td)["next"]
    frame = env.render(row=1)
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[-1] == 3 and frame.shape == first.shape
    assert not np.array_equal(frame, first)
    with pytest.raises(ValueError, match="row"):
        env.render(row=2)
