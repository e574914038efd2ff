"""The package's attention network as a BenchMARL model: MAPPO (per-aircraft and per-frame
centralised critics) and IPPO train with it, its actor exports as a package PPO checkpoint
that flies the same codes, and the centralised critic reads the whole airspace without
depending on the slots' order. Runs where BenchMARL is importable (``.venv-benchmarl``)."""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("benchmarl", reason="BenchMARL is not installed here: create .venv-benchmarl with "
                    "`bash tools/benchmarl_venv.sh`")

import torch  # noqa: E402
from benchmarl.experiment import Experiment  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from torchrl.envs.utils import ExplorationType, set_exploration_type  # noqa: E402
from uas_sep_env.baselines.ppo import PPOPolicy  # noqa: E402

from uas_sep_env import UASSepTorchEnv  # noqa: E402
from uas_sep_env.adapters.benchmarl import (  # noqa: E402
    AttentionModel,
    AttentionModelConfig,
    UASSepTask,
    experiment_config,
    export_attention_policy,
    ippo_config,
    mappo_config,
)
from uas_sep_env.apps.evaluation import evaluate  # noqa: E402
from uas_sep_env.keys import ACTION_KEY, OBSERVATION_KEY  # noqa: E402

from ._benchmarl_common import SCENARIO, load_example  # noqa: E402

ENVS, STEPS = 4, 60


def _model(layout: Any) -> AttentionModelConfig:
    return AttentionModelConfig.for_layout(layout, embed_dim=16, num_heads=2)


def _experiment(algorithm: str, folder: Path, per_aircraft: bool = True, iters: int = 2) -> Experiment:
    task = UASSepTask.DEFAULT.get_task({"scenario": SCENARIO, "normalize_observation": False})
    layout = UASSepTorchEnv(num_envs=1, scenario=SCENARIO).layout
    knobs: dict[str, Any] = {"normalize_advantage": True}
    if algorithm == "mappo":
        knobs["share_param_critic"] = not per_aircraft
    config = experiment_config(
        max_n_iters=iters, max_n_frames=None, on_policy_n_envs_per_worker=ENVS,
        on_policy_collected_frames_per_batch=ENVS * STEPS, on_policy_minibatch_size=120,
        on_policy_n_minibatch_iters=1, evaluation=False, save_folder=str(folder), create_json=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return Experiment(task=task, algorithm_config=(mappo_config if algorithm == "mappo" else ippo_config)(**knobs),
                          model_config=_model(layout), critic_model_config=_model(layout), seed=3, config=config)


def _rows(steps: int = 40) -> torch.Tensor:
    """``(2, N, F)`` physical rows of the test scenario after ``steps`` held seconds."""
    env = UASSepTorchEnv(num_envs=2, scenario=SCENARIO, seed=0)

    def hold(td: TensorDict) -> TensorDict:
        return td.set(ACTION_KEY, torch.ones(2, env.n_flights, dtype=torch.long))

    return env.rollout(steps, hold).get(OBSERVATION_KEY)[:, -1]


@pytest.mark.parametrize(("algorithm", "per_aircraft"), [("mappo", True), ("mappo", False), ("ippo", True)])
def test_trains_and_exports_a_checkpoint_flying_the_same_codes(algorithm: str, per_aircraft: bool,
                                                                tmp_path: Path) -> None:
    experiment = _experiment(algorithm, tmp_path, per_aircraft)
    rows = _rows()
    td = TensorDict({OBSERVATION_KEY: rows}, batch_size=[2])
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        before = experiment.policy(td.clone()).get(ACTION_KEY)
    flying = rows[..., 0] > 0
    assert bool(flying.any())
    assert bool((before[flying] == 1).all())  # starts near hold, as the package's PPO
    actor = next(m for m in experiment.policy.modules() if isinstance(m, AttentionModel))
    start = {k: v.clone() for k, v in actor.state_dict().items()}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        experiment.run()
    assert any(not torch.equal(v, actor.state_dict()[k]) for k, v in start.items())  # it learned something
    path = export_attention_policy(experiment, tmp_path / "policy.pt", metadata={"algorithm": algorithm})
    policy = PPOPolicy.load(path)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        out = experiment.policy(td.clone())
    torch.testing.assert_close(policy.logits(rows)[flying], out.get(("agents", "logits"))[flying])
    assert torch.equal(policy.act(rows, flying)[flying], out.get(ACTION_KEY)[flying])
    assert len(evaluate(policy, episodes=1, seed=0, scenario=SCENARIO, progress=False).episodes) == 1


def _critic(experiment: Experiment) -> AttentionModel:
    loss = experiment.losses["agents"]
    return next(m for m in loss.critic_network.modules() if isinstance(m, AttentionModel))


def test_per_aircraft_critic_reads_the_airspace_whatever_the_slot_order(tmp_path: Path) -> None:
    critic = _critic(_experiment("mappo", tmp_path, per_aircraft=True, iters=1))
    assert critic.centralised and critic.output_has_agent_dim
    rows = _rows()
    flying = rows[..., 0] > 0
    key = critic.in_key
    values = critic(TensorDict({key: rows}, batch_size=[2])).get(critic.out_key)
    assert values.shape == (*rows.shape[:-1], 1)
    assert bool((values[~flying] == 0).all())
    assert len(set(values[flying].flatten().tolist())) > 1  # one value per aircraft
    order = torch.randperm(rows.shape[1], generator=torch.Generator().manual_seed(1))
    permuted = critic(TensorDict({key: rows[:, order]}, batch_size=[2])).get(critic.out_key)
    torch.testing.assert_close(permuted, values[:, order])
    # an aircraft's value depends on the others: change one flying aircraft's row
    changed = rows.clone()
    b, n = flying.nonzero()[0].tolist()
    changed[b, n, 0] += 5.0
    other = critic(TensorDict({key: changed}, batch_size=[2])).get(critic.out_key)
    rest = flying.clone()
    rest[b, n] = False
    assert not torch.allclose(other[b][rest[b]], values[b][rest[b]])


def test_per_frame_critic_gives_one_value_per_frame(tmp_path: Path) -> None:
    critic = _critic(_experiment("mappo", tmp_path, per_aircraft=False, iters=1))
    assert not critic.output_has_agent_dim
    rows = _rows()
    values = critic(TensorDict({critic.in_key: rows}, batch_size=[2])).get(critic.out_key)
    assert values.shape == (2, 1)


def test_the_actor_must_be_shared_and_decentralised(tmp_path: Path) -> None:
    experiment = _experiment("ippo", tmp_path, iters=1)
    actor = next(m for m in experiment.policy.modules() if isinstance(m, AttentionModel))
    config = _model(actor.layout)
    with pytest.raises(ValueError, match="share_policy_params"):
        config.get_model(input_spec=actor.input_spec, output_spec=actor.output_spec, agent_group="agents",
                         input_has_agent_dim=True, n_agents=actor.n_agents, centralised=False, share_params=False,
                         device="cpu", action_spec=actor.action_spec)


def test_example_trains_the_attention_model_and_evaluates_its_checkpoint(tmp_path: Path) -> None:
    module = load_example()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert module.main(["--smoke", "--algorithm", "mappo", "--model", "attention", "--critic-output",
                            "aircraft", "--critic-loss", "smooth_l1", "--critic-coef", "0.5", "--max-grad-norm", "1",
                            "--keep-best", "2", "--confirm-episodes", "2", "--out", str(tmp_path)]) == 0
    policy = PPOPolicy.load(tmp_path / "policy.pt")
    assert policy.network.embed_dim == 16
    assert '"nmac_count"' in (tmp_path / "evaluation.json").read_text()
    # --keep-best: the screened actors and the final one confirmed; policy.pt is the chosen one
    selection = json.loads((tmp_path / "selection.json").read_text())
    assert [c["file"] for c in selection["candidates"]][-1] == "final.pt" and len(selection["candidates"]) >= 2
    chosen = PPOPolicy.load(tmp_path / "candidates" / selection["chosen"])
    for key, value in chosen.network.state_dict().items():
        assert torch.equal(value, policy.network.state_dict()[key])
    assert policy.metadata["selection"] == selection["chosen"]
    recorded = json.loads((tmp_path / "run_config.json").read_text())["arguments"]
    assert (recorded["critic_loss"], recorded["critic_coef"], recorded["max_grad_norm"]) == ("smooth_l1", 0.5, 1.0)
    with pytest.raises(SystemExit, match="--frame world"):
        module.main(["--smoke", "--model", "attention", "--frame", "ownship", "--out", str(tmp_path / "x")])


def test_example_attention_run_replays_bit_for_bit(tmp_path: Path) -> None:
    """``--replay`` of an attention-model run's run_config.json trains the same actor."""
    module = load_example()
    first, again = tmp_path / "first", tmp_path / "again"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert module.main(["--smoke", "--algorithm", "mappo", "--model", "attention", "--critic-output",
                            "aircraft", "--out", str(first)]) == 0
        assert module.main(["--replay", str(first / "run_config.json"), "--out", str(again)]) == 0
    a, b = (PPOPolicy.load(d / "policy.pt").network.state_dict() for d in (first, again))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
