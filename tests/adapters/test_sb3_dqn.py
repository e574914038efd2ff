"""Stock SB3 ``DQN("MlpPolicy")`` on the per-aircraft VecEnv (issue 29 item 6, the "SB3 DQN
per-aircraft" row): a few thousand decisions of learning run on ``make_agent_vec_env`` with
the recipe's settings scaled down, the model saves with ``save_model``, its ``.zip`` evaluates
through ``uas-sep evaluate`` read as data, and the same seed gives the same Q-network."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from stable_baselines3 import DQN

from tests.adapters.test_sb3_zip import SHORT, SHORT_TOML, observations
from uas_sep_env.adapters.sb3 import load_sb3_policy, make_agent_vec_env, save_model
from uas_sep_env.apps.cli import main
from uas_sep_env.layout import ObservationLayout

RECIPE = {"train_freq": 1, "gradient_steps": 4, "gamma": 0.99, "n_steps": 3, "exploration_initial_eps": 1.0,
          "exploration_final_eps": 0.02, "max_grad_norm": 10.0}
"""examples/sb3_agent_dqn.py's settings that do not depend on the scale of the run."""
DECISIONS = 4_000


@pytest.fixture(autouse=True)
def one_thread():  # type: ignore[no-untyped-def]
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def short_run(seed: int) -> tuple[DQN, object, dict[str, torch.Tensor]]:
    """A few thousand decisions of the recipe on 2 rows of the short scenario; the model, its
    env and the Q-network's initial weights."""
    env = make_agent_vec_env(2, seed=seed, scenario=SHORT)
    model = DQN("MlpPolicy", env, buffer_size=20_000, learning_starts=500, batch_size=64,
                target_update_interval=1_000, exploration_fraction=0.1, seed=seed, device="cpu", **RECIPE)
    initial = {k: v.clone() for k, v in model.q_net.state_dict().items()}
    model.learn(total_timesteps=DECISIONS)
    return model, env, initial


@pytest.fixture(scope="module")
def trained() -> tuple[DQN, object, dict[str, torch.Tensor]]:
    torch.set_num_threads(1)
    return short_run(seed=3)


def test_a_few_thousand_decisions_learn(trained) -> None:  # type: ignore[no-untyped-def]
    model, env, initial = trained
    assert model.num_timesteps >= DECISIONS and model.n_envs == env.num_envs == 2 * 4
    assert model._n_updates >= 4 * (DECISIONS - 500) // env.num_envs - 4  # gradient_steps per vector step
    assert model.exploration_rate == pytest.approx(0.02)
    moved = [k for k, v in model.q_net.state_dict().items() if not torch.equal(v, initial[k])]
    assert moved == list(initial), "every Q-network tensor moves in learning"
    assert model.replay_buffer.full or model.replay_buffer.pos > 0
    flights = list(model.ep_info_buffer)
    assert flights and all(f["l"] >= 1 for f in flights), "flights, not empty-slot steps, are SB3's episodes"


def test_the_saved_zip_evaluates_through_the_cli(trained, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    model, env, _ = trained
    path = save_model(model, tmp_path / "dqn", env, training={"decisions": int(model.num_timesteps)})
    with zipfile.ZipFile(path) as archive:
        description = json.loads(archive.read("uas_sep_env.json"))
    assert description["algorithm"] == "DQN" and description["activation"] == "relu"
    policy = load_sb3_policy(path, ObservationLayout())  # as data: the Q-network, acting greedily
    assert policy.net.sizes == [44, 64, 64] and policy.net.head.out_features == 3
    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT_TOML)
    out_json = tmp_path / "eval.json"
    assert main(["evaluate", "--policy", str(path), "--episodes", "1", "--scenario", str(scenario),
                 "--json", str(out_json)]) == 0
    record = json.loads(out_json.read_text())
    assert record["episodes"] == 1 and record["summary"]["completed_fraction"]["mean"] > 0
    assert main(["evaluate", "--policy", str(path), "--episodes", "1", "--scenario", str(scenario),
                 "--sample"]) == 2  # a Q-network acts greedily: refused, one line


def test_the_same_seed_gives_the_same_q_network(trained) -> None:  # type: ignore[no-untyped-def]
    model, _, _ = trained
    again, _, _ = short_run(seed=3)
    for key, value in model.q_net.state_dict().items():
        np.testing.assert_array_equal(again.q_net.state_dict()[key].numpy(), value.numpy(), err_msg=key)


def test_the_leaderboard_model_loads_as_data_and_acts_greedily() -> None:
    """results/leaderboard/sb3_agent_dqn.zip (the row's model): the Q-network rebuilt from its
    tensors, its training record within the row's budget, greedy codes for every aircraft."""
    path = Path(__file__).resolve().parents[2] / "results" / "leaderboard" / "sb3_agent_dqn.zip"
    policy = load_sb3_policy(path, ObservationLayout())
    assert policy.kind == "per_aircraft" and policy.frame == "world" and policy.net.activation == "relu"
    with zipfile.ZipFile(path) as archive:
        description = json.loads(archive.read("uas_sep_env.json"))
    training = description["training"]
    assert description["algorithm"] == "DQN" and training["rows"] == 16 and training["seed"] == 0
    assert training["wall_time_s"] <= 25 * 60 + 5 and training["torch_threads"] == 1
    raw = observations(steps=10)[-1]
    codes = policy.act(torch.as_tensor(raw["observation"]), torch.as_tensor(raw["active"].astype(bool)))
    q = policy.logits(torch.as_tensor(raw["observation"]), torch.as_tensor(raw["active"].astype(bool)))
    assert torch.equal(codes, q.argmax(-1)) and set(codes.unique().tolist()) <= {0, 1, 2}


def test_the_docs_quote_the_leaderboard_record() -> None:
    """docs/ecosystem.md's SB3 DQN figure is the nominal condition of the committed row."""
    root = Path(__file__).resolve().parents[2]
    nominal = json.loads((root / "results" / "leaderboard" / "sb3_agent_dqn.json").read_text())["row"]["nominal_nmac"]
    text = (root / "docs" / "ecosystem.md").read_text()
    section = text[text.index("\n### SB3 DQN\n"):text.index("\n## Gymnasium's own wrappers\n")]
    quoted = f"**{nominal['mean']:.2f} [{nominal['low']:.2f}, {nominal['high']:.2f}] NMAC/episode**"
    assert nominal["n"] == 100 and quoted in section
