"""RLlib on the uas-sep env: the MultiAgentEnv (every slot's spaces, agents are the flights,
``__all__`` at the PettingZoo episode end), the weights-only export of the shared actor acts
as RLlib's module does, and the example's smoke mode on a local Ray instance.

Runs in the RLlib venv (``bash tools/rllib_venv.sh`` then
``.venv-rllib/bin/python -m pytest tests/adapters/test_rllib.py``); skipped where Ray RLlib is
not importable (ray[rllib] 2.61 pins gymnasium 1.2.2, the main venv runs a newer one).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ray.rllib", reason="Ray RLlib is not installed here: create .venv-rllib with "
                                        "tools/rllib_venv.sh")

import torch  # noqa: E402
from uas_sep_env.baselines.row_mlp import RowMLPPolicy  # noqa: E402

from uas_sep_env.adapters.pettingzoo import agent_name  # noqa: E402
from uas_sep_env.adapters.rllib import UASSepMultiAgentEnv, export_shared_actor  # noqa: E402
from uas_sep_env.scenario import Scenario  # noqa: E402

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "rllib_ppo.py"


def test_spaces_cover_every_slot_and_agents_are_the_flights(tiny_scenario: Scenario) -> None:
    env = UASSepMultiAgentEnv({"scenario": tiny_scenario})
    assert set(env.observation_spaces) == set(env.action_spaces) == {agent_name(i) for i in range(6)}
    observations, infos = env.reset(seed=0)
    assert set(observations) == set(env.agents) and len(env.agents) < 6 and infos == {}
    flown: set[str] = set()
    while True:
        before = set(env.agents)
        observations, rewards, terminations, truncations, infos = env.step({a: 1 for a in env.agents})
        assert set(rewards) == set(observations) and infos == {}
        flown |= before
        for agent in before:
            assert terminations[agent] == (agent not in env.agents)  # its episode ends when it arrives
        if terminations["__all__"] or truncations["__all__"]:
            break
        assert env.agents  # RLlib's episode runs while any aircraft does
    assert terminations["__all__"] and not truncations["__all__"] and env.agents == []
    assert flown == set(env.possible_agents)


def test_the_time_limit_truncates_the_episode(tiny_scenario: Scenario) -> None:
    short = Scenario(name="short", routes=tiny_scenario.routes, spawn_window_s=120.0, min_spawn_spacing_m=150.0,
                     time_limit_s=150)
    env = UASSepMultiAgentEnv({"scenario": short})
    env.reset(seed=0)
    while True:
        *_, terminations, truncations, _ = env.step({a: 1 for a in env.agents})
        if terminations["__all__"] or truncations["__all__"]:
            break
    assert truncations["__all__"] and not terminations["__all__"]
    with pytest.raises(ValueError, match="fixed_agents"):
        UASSepMultiAgentEnv({"fixed_agents": True})


@pytest.mark.parametrize("shared_encoder", [False, True], ids=["separate", "vf_share_layers"])
def test_the_exported_actor_acts_as_rllibs_module(tmp_path: Path, shared_encoder: bool) -> None:
    from ray.rllib.algorithms.ppo.torch.default_ppo_torch_rl_module import DefaultPPOTorchRLModule
    from ray.rllib.core.columns import Columns
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    env = UASSepMultiAgentEnv({"scale_observations": True})
    torch.manual_seed(0)  # the module's initial weights (an unseeded draw may argmax every row alike)
    module = DefaultPPOTorchRLModule(observation_space=env.observation_spaces["uav_0"],
                                     action_space=env.action_spaces["uav_0"], inference_only=False,
                                     model_config=DefaultModelConfig(fcnet_hiddens=[32, 16], fcnet_activation="tanh",
                                                                     vf_share_layers=shared_encoder))
    scale = env.par_env.layout.scale()
    pt, _ = export_shared_actor(module, tmp_path / "actor", activation="tanh", scale=scale)
    assert sorted(torch.load(pt, weights_only=True)) == [f"{i}.{p}" for i in (0, 2, 4) for p in ("bias", "weight")]
    rows = torch.as_tensor(np.random.default_rng(0).uniform(-1, 1, (300, 44)), dtype=torch.float32)
    with torch.no_grad():
        logits = module.forward_inference({Columns.OBS: rows})[Columns.ACTION_DIST_INPUTS]
    policy = RowMLPPolicy.load(pt)
    codes = policy.act(rows * torch.as_tensor(scale), torch.ones(300, dtype=torch.bool))  # physical units in
    assert torch.equal(codes, logits.argmax(-1)) and len(codes.unique()) > 1


def test_the_example_trains_on_a_local_ray_and_evaluates(tmp_path: Path) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, str(EXAMPLE), "--smoke", "--out", str(tmp_path / "ppo")], cwd=tmp_path,
                          env=env, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-4000:]
    assert "iteration 2:" in done.stdout and "nmac_count" in done.stdout
    assert (tmp_path / "ppo_actor.pt").is_file() and (tmp_path / "ppo_eval.json").is_file()


def test_the_docs_config_block_runs() -> None:
    import re

    doc = (Path(__file__).resolve().parents[2] / "docs" / "ecosystem.md").read_text()
    section = doc[doc.index("\n## RLlib\n"):]
    [block] = re.findall(r"```python\n(.*?)```", section, re.S)
    namespace: dict = {}
    exec(compile(block, "docs/ecosystem.md RLlib", "exec"), namespace)
    config = namespace["config"]
    assert set(config.policies) == {"shared"} and config.policy_mapping_fn("uav_7", None) == "shared"
