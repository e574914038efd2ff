"""The weights-only shared row MLP: file round trip (nothing unpickled), arg-max and sampled
codes, slots not flying hold, an SB3 MlpPolicy actor exported into it acts as SB3 does."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from uas_sep_env.baselines.row_mlp import RowMLPPolicy, row_mlp

from uas_sep_env import UASSepTorchEnv
from uas_sep_env.keys import ACTION_KEY, ACTIVE_KEY, OBSERVATION_KEY


def test_save_load_round_trip_is_weights_only(tmp_path) -> None:  # type: ignore[no-untyped-def]
    torch.manual_seed(0)
    network = row_mlp(44, [16, 8], "relu")
    scale = np.linspace(1.0, 2.0, 44)
    pt, js = RowMLPPolicy.save(tmp_path / "actor", network, hidden=[16, 8], activation="relu", scale=scale,
                               source={"library": "test"})
    state = torch.load(pt, weights_only=True)  # plain tensors
    assert sorted(state) == ["0.bias", "0.weight", "2.bias", "2.weight", "4.bias", "4.weight"]
    fields = json.loads(js.read_text())
    assert fields["hidden"] == [16, 8] and fields["activation"] == "relu" and len(fields["observation_scale"]) == 44
    policy = RowMLPPolicy.load(tmp_path / "actor")
    rows = torch.randn(3, 65, 44) * 100
    active = torch.rand(3, 65) > 0.3
    codes = policy.act(rows, active)
    expected = network(rows / torch.as_tensor(scale, dtype=torch.float32)).argmax(-1)
    assert torch.equal(codes[active], expected[active]) and (codes[~active] == 1).all()


def test_sampled_codes_replay_from_the_policys_generator() -> None:
    policy = RowMLPPolicy(row_mlp(44, [8]), deterministic=False, seed=3)
    rows, active = torch.randn(4, 65, 44), torch.ones(4, 65, dtype=torch.bool)
    first = policy.act(rows, active)
    policy.reset(3)
    assert torch.equal(policy.act(rows, active), first) and len(first.unique()) == 3


def test_it_flies_in_the_torchrl_env() -> None:
    env = UASSepTorchEnv(num_envs=2, seed=0)
    policy = RowMLPPolicy(row_mlp(env.layout.size, [8]), env.layout.scale(), env.layout)
    td = env.reset()
    td = policy(td)
    assert td[ACTION_KEY].shape == (2, 65) and (td[ACTION_KEY][~td[ACTIVE_KEY].reshape(2, 65)] == 1).all()
    assert isinstance(td, TensorDict) and td[OBSERVATION_KEY].shape == (2, 65, 44)


def test_an_sb3_mlp_actor_exports_into_it(tmp_path) -> None:  # type: ignore[no-untyped-def]
    pytest.importorskip("stable_baselines3")
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    class Rows(gym.Env):  # a Box(44) / Discrete(3) env, just to build the policy
        observation_space = gym.spaces.Box(-1.0, 1.0, (44,), dtype=np.float32)
        action_space = gym.spaces.Discrete(3)

        def reset(self, *, seed=None, options=None):  # type: ignore[no-untyped-def]
            return np.zeros(44, np.float32), {}

        def step(self, action):  # type: ignore[no-untyped-def]
            return np.zeros(44, np.float32), 0.0, True, False, {}

    model = PPO("MlpPolicy", make_vec_env(Rows, 1), seed=0, device="cpu")
    body, head = model.policy.mlp_extractor.policy_net, model.policy.action_net
    network = row_mlp(44, [64, 64], "tanh")
    linears = [m for m in (*body, head) if isinstance(m, torch.nn.Linear)]
    for source, target in zip(linears, [m for m in network if isinstance(m, torch.nn.Linear)], strict=True):
        target.load_state_dict(source.state_dict())
    RowMLPPolicy.save(tmp_path / "sb3", network, hidden=[64, 64], activation="tanh")
    policy = RowMLPPolicy.load(tmp_path / "sb3")
    rows = np.random.default_rng(0).uniform(-1, 1, (200, 44)).astype(np.float32)
    sb3_codes, _ = model.predict(rows, deterministic=True)
    ours = policy.act(torch.as_tensor(rows), torch.ones(200, dtype=torch.bool)).numpy()
    np.testing.assert_array_equal(ours, sb3_codes)


def test_bad_arguments(tmp_path) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match="activation"):
        row_mlp(44, [8], "gelu")
    with pytest.raises(ValueError, match=">= 1"):
        row_mlp(44, [0])
    with pytest.raises(TypeError, match="network"):
        RowMLPPolicy("net")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="scale"):
        RowMLPPolicy(row_mlp(44, [8]), scale=np.zeros(44))
    with pytest.raises(FileNotFoundError, match="row MLP"):
        RowMLPPolicy.load(tmp_path / "missing")


def test_an_export_runs_by_path_through_the_registry_and_the_cli(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    """``.pt`` + ``.json`` (in_features, hidden) is a row-MLP export, not a PPO checkpoint."""
    from uas_sep_env.baselines.registry import make_policy

    from uas_sep_env.apps.cli import main
    from uas_sep_env.layout import ObservationLayout

    torch.manual_seed(0)
    network = row_mlp(44, [8], "tanh")
    pt, _ = RowMLPPolicy.save(tmp_path / "actor", network, hidden=[8], activation="tanh", scale=np.full(44, 100.0))
    assert isinstance(make_policy(str(pt), ObservationLayout()), RowMLPPolicy)
    assert main(["evaluate", "--policy", str(pt), "--episodes", "1", "--num-envs", "1"]) == 0
    assert "nmac_count" in capsys.readouterr().out
    (tmp_path / "actor.json").write_text("{}")  # no longer an export: read as a PPO checkpoint, refused
    with pytest.raises((ValueError, KeyError, RuntimeError)):
        make_policy(str(pt), ObservationLayout())
