"""BenchMARL on the uas-sep env: MAPPO and IPPO experiments for a few iterations on a small
scenario, their logged episode metrics, what the policy sees, GAE with per-aircraft done, the
masked loss, seeds, the task yaml, the export and the example's smoke mode.

Runs in the BenchMARL venv (``bash tools/benchmarl_venv.sh`` then
``.venv-benchmarl/bin/python -m pytest tests/adapters/test_benchmarl.py``); skipped where
BenchMARL is not importable (the main environment's torchrl is too new for BenchMARL 1.5).
"""

from __future__ import annotations

import csv
import math
import warnings
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("benchmarl", reason="BenchMARL is not installed here: create .venv-benchmarl with "
                                        "tools/benchmarl_venv.sh (BenchMARL 1.5 needs torchrl < 0.12)")

import torch  # noqa: E402
from benchmarl.experiment import Experiment  # noqa: E402
from benchmarl.models.mlp import MlpConfig  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from torchrl.envs import Compose, TransformedEnv  # noqa: E402
from torchrl.envs.utils import ExplorationType, set_exploration_type  # noqa: E402
from torchrl.objectives import ClipPPOLoss  # noqa: E402

from uas_sep_env import UASSepTorchEnv  # noqa: E402
from uas_sep_env.adapters.benchmarl import (  # noqa: E402
    BenchMARLPolicy,
    EpisodeMetricsCallback,
    MaskedClipPPOLoss,
    UASSepTask,
    base_env,
    experiment_config,
    export_policy,
    ippo_config,
    mappo_config,
)
from uas_sep_env.apps.evaluation import evaluate  # noqa: E402
from uas_sep_env.filters import GNSSDegradationTransform  # noqa: E402
from uas_sep_env.keys import ACTION_KEY, OBSERVATION_KEY  # noqa: E402
from uas_sep_env.scenario import Scenario  # noqa: E402

from ._benchmarl_common import SCENARIO, load_example  # noqa: E402

ENVS, STEPS, ITERS, SEED = 4, 80, 3, 11
"""3 iterations of 80 steps: every row's first episode ends inside the collection."""


def _experiment(algorithm: str, folder: Path, task_config: dict[str, Any] | None = None, iters: int = ITERS,
                evaluation: bool = True) -> tuple[Experiment, EpisodeMetricsCallback]:
    make = mappo_config if algorithm == "mappo" else ippo_config
    task = UASSepTask.DEFAULT.get_task({"scenario": SCENARIO, **(task_config or {})})
    model = MlpConfig.get_from_yaml()
    model.num_cells = [16]
    config = experiment_config(
        max_n_iters=iters, max_n_frames=None, on_policy_n_envs_per_worker=ENVS,
        on_policy_collected_frames_per_batch=ENVS * STEPS, on_policy_minibatch_size=160,
        on_policy_n_minibatch_iters=1, evaluation=evaluation, evaluation_interval=ENVS * STEPS * iters,
        evaluation_episodes=2, save_folder=str(folder), create_json=False)
    callback = EpisodeMetricsCallback()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        experiment = Experiment(task=task, algorithm_config=make(normalize_advantage=True), model_config=model,
                                seed=SEED, config=config, callbacks=[callback])
    return experiment, callback


@pytest.fixture(scope="module", params=["mappo", "ippo"])
def trained(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A MAPPO (with a degradation and CBF stage stack from the task config) and an IPPO
    experiment, run for ``ITERS`` iterations with an evaluation at the first and the last."""
    algorithm = request.param
    folder = tmp_path_factory.mktemp(algorithm)
    stages = {"degradation_R": 0.5, "filter": "action", "R_max": 0.5} if algorithm == "mappo" else {}
    experiment, callback = _experiment(algorithm, folder, stages)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        experiment.run()
    scalars = experiment.folder_name / experiment.name / "scalars"
    return {"algorithm": algorithm, "experiment": experiment, "callback": callback, "scalars": scalars,
            "folder": folder}


def _transform_names(env: Any) -> list[str]:
    """Class names of every transform between ``env`` and its base env, innermost first."""
    names: list[str] = []
    while isinstance(env, TransformedEnv):
        inner = list(env.transform) if hasattr(env.transform, "__iter__") else [env.transform]
        names = [type(t).__name__ for t in inner] + names
        env = env.base_env
    return names


def _csv(path: Path) -> list[float]:
    with path.open() as fh:
        return [float(row[1]) for row in csv.reader(fh)]


def test_episode_metrics_reach_the_csv_logger(trained: dict[str, Any]) -> None:
    scalars = trained["scalars"]
    for prefix in ("eval_episode", "collection_episode"):
        for metric in ("nmac_count", "mean_min_separation_m", "completed_fraction", "mean_delay_s"):
            values = _csv(scalars / f"{prefix}_{metric}_mean.csv")
            assert values and all(math.isfinite(v) for v in values), (prefix, metric, values)
    evaluations = trained["callback"].evaluations
    assert [e["iteration"] for e in evaluations] == [0, ITERS - 1]
    logged = _csv(scalars / "eval_episode_nmac_count_mean.csv")
    assert logged == pytest.approx([e["summary"]["nmac_count"][0] for e in evaluations])
    assert _csv(scalars / "eval_episode_unfinished.csv") == [0.0, 0.0]
    assert _csv(scalars / "train_agents_active_fraction.csv")[0] < 1.0


def test_evaluation_episodes_end_with_the_traffic(trained: dict[str, Any]) -> None:
    """Rollouts last the scenario's time limit (never cut) and are cut at the traffic's end
    (never padded): BenchMARL's episode length is each episode's own duration."""
    experiment = trained["experiment"]
    assert experiment.max_steps == SCENARIO.time_limit_s
    lengths = _csv(trained["scalars"] / "eval_reward_episode_len_mean.csv")
    for evaluation, length in zip(trained["callback"].evaluations, lengths, strict=True):
        records = evaluation["records"]
        assert length == pytest.approx(sum(r["time_s"] for r in records) / len(records))
        assert all(r["truncated"] == 0.0 and r["completed_fraction"] == 1.0 for r in records)
        assert all(r["time_s"] < SCENARIO.time_limit_s for r in records)


def test_the_policy_never_sees_info(trained: dict[str, Any]) -> None:
    experiment = trained["experiment"]
    assert list(experiment.observation_spec.keys(True, True)) == [OBSERVATION_KEY]
    assert list(experiment.policy.in_keys) == [OBSERVATION_KEY]
    critic = experiment.losses["agents"].critic_network
    assert list(critic.in_keys) == [OBSERVATION_KEY]
    n = base_env(experiment.test_env).n_flights
    td = TensorDict({OBSERVATION_KEY: torch.rand(2, n, 44)}, batch_size=[2])  # nothing else: no info, no mask
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        out = experiment.policy(td)
    assert out.get(ACTION_KEY).shape == (2, n)


def test_stage_stack_from_the_task_config(trained: dict[str, Any]) -> None:
    scalars = trained["scalars"]
    has_cbf = (scalars / "collection_agents_info_cbf_overridden.csv").is_file()
    assert has_cbf == (trained["algorithm"] == "mappo")
    names = _transform_names(trained["experiment"].test_env)
    task = ["PerAircraftDone", "FlattenAgentInfo", "ObservationNorm"]
    stages = ["GNSSDegradationTransform", "CBFActionFilterTransform"] if trained["algorithm"] == "mappo" else []
    assert names == stages + task


def test_export_matches_the_benchmarl_actor(trained: dict[str, Any], tmp_path: Path) -> None:
    experiment = trained["experiment"]
    policy = export_policy(experiment, tmp_path / "policy.pt")
    assert torch.load(tmp_path / "policy.pt", weights_only=True)["metadata"]["versions"]["benchmarl"] == "1.5.2"
    loaded = BenchMARLPolicy.load(tmp_path / "policy.pt")
    env = UASSepTorchEnv(num_envs=2, scenario=SCENARIO, seed=0)

    def hold(td: TensorDict) -> TensorDict:
        return td.set(ACTION_KEY, torch.ones(2, env.n_flights, dtype=torch.long))

    td = env.rollout(30, hold)
    physical = td.get(OBSERVATION_KEY)[:, -1]
    scaled = TensorDict({OBSERVATION_KEY: physical / torch.as_tensor(env.layout.scale())}, batch_size=[2])
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        out = experiment.policy(scaled)
    assert torch.allclose(loaded.logits(physical), out.get(("agents", "logits")), atol=1e-5)
    assert torch.equal(loaded.act(physical, torch.ones(2, env.n_flights, dtype=torch.bool)), out.get(ACTION_KEY))
    assert policy.metadata["algorithm"] == f"masked{trained['algorithm']}"
    result = evaluate(loaded, episodes=2, seed=0, scenario=SCENARIO, progress=False)
    assert len(result.episodes) == 2


@pytest.fixture(scope="module")
def batch(tmp_path_factory: pytest.TempPathFactory) -> tuple[Experiment, Any]:
    """One collected, processed batch of a fresh IPPO experiment (advantages computed)."""
    experiment, _ = _experiment("ippo", tmp_path_factory.mktemp("batch"), iters=1, evaluation=False)
    raw = next(iter(experiment.collector))
    experiment.collector.shutdown()
    group = raw.exclude(*experiment._get_excluded_keys("agents"))
    return experiment, (raw, experiment.algorithm.process_batch("agents", group))


def test_gae_ends_each_aircraft_at_its_arrival(batch: tuple[Experiment, Any]) -> None:
    """Per-aircraft done reaches GAE: at an arrival the value target is the reward alone
    (no bootstrap through the emptied slot), while the row goes on."""
    _, (raw, processed) = batch
    info_terminated = raw.get(("next", "agents", "info", "terminated"))
    arrivals = info_terminated & ~raw.get(("next", "terminated")).unsqueeze(-1).expand_as(info_terminated)
    assert arrivals.sum() >= 3
    assert torch.equal(processed.get(("next", "agents", "done")), raw.get(("next", "agents", "info", "done")))
    target = processed.get(("agents", "value_target"))
    reward = processed.get(("next", "agents", "reward"))
    assert torch.allclose(target[arrivals], reward[arrivals], atol=1e-5)


def test_masked_loss_ignores_inactive_slots(batch: tuple[Experiment, Any]) -> None:
    experiment, (_, processed) = batch
    loss = experiment.losses["agents"]
    assert isinstance(loss, MaskedClipPPOLoss)
    data = processed.reshape(-1)
    active = data.get(("agents", "active"))
    assert active.any() and not active.all()
    noisy = data.clone()
    for key in (("agents", "advantage"), ("agents", "value_target")):
        value = noisy.get(key)
        noisy.set(key, torch.where(active, value, value + 1e3 * torch.randn_like(value)))
    clean_out, noisy_out = loss(data), loss(noisy)
    for key in ("loss_objective", "loss_critic"):
        assert torch.allclose(clean_out[key], noisy_out[key], rtol=1e-5), key
    # TorchRL's plain loss on the same modules is moved by the inactive slots (the test can fail)
    plain = ClipPPOLoss(actor=loss.actor_network, critic=loss.critic_network, normalize_advantage=False)
    plain.set_keys(**{k: getattr(loss.tensor_keys, k) for k in
                      ("reward", "action", "done", "terminated", "advantage", "value_target", "value",
                       "sample_log_prob")})
    assert not torch.allclose(plain(data)["loss_critic"], plain(noisy)["loss_critic"])
    # the masked mean itself
    unreduced = ClipPPOLoss(actor=loss.actor_network, critic=loss.critic_network, normalize_advantage=False,
                            reduction="none", loss_critic_type=loss.loss_critic_type)
    unreduced.set_keys(**{k: getattr(loss.tensor_keys, k) for k in ("advantage", "value_target", "value",
                                                                    "sample_log_prob", "action")})
    per_entry = unreduced(data)["loss_critic"]
    m = active.squeeze(-1)
    assert torch.allclose(clean_out["loss_critic"], per_entry[m].mean(), rtol=1e-5)


def test_seeds_reach_every_stage(tiny_scenario: Scenario) -> None:
    """The task's env (a random threat model inside) equals one built by hand with the same
    seed; row b flies seed + b; another seed changes the draws."""
    task = UASSepTask.DEFAULT.get_task({"scenario": tiny_scenario, "degradation_R": 0.5,
                                        "degradation_model": "contamination"})

    def hold(td: TensorDict) -> TensorDict:
        return td.set(ACTION_KEY, torch.ones(td.get(OBSERVATION_KEY).shape[:-1], dtype=torch.long))

    def observations(env: Any) -> torch.Tensor:
        return env.rollout(80, hold, break_when_any_done=False).get(OBSERVATION_KEY)

    by_task = observations(task.get_env_fun(2, False, 7, "cpu")())
    by_hand = observations(TransformedEnv(UASSepTorchEnv(num_envs=2, scenario=tiny_scenario, seed=7),
                                          GNSSDegradationTransform(0.5, model="contamination")))
    shifted = observations(task.get_env_fun(2, False, 8, "cpu")())
    assert torch.equal(by_task, by_hand)
    assert torch.equal(shifted[0], by_task[1])
    assert not torch.equal(shifted[1], by_task[1])
    nominal = observations(UASSepTorchEnv(num_envs=2, scenario=tiny_scenario, seed=7))
    assert not torch.equal(nominal, by_task), "the degradation drew nothing"


def test_experiment_seed_reaches_the_envs(trained: dict[str, Any]) -> None:
    experiment = trained["experiment"]
    assert base_env(experiment.test_env).airspace.row_seed.tolist() == [SEED, SEED + 1]


def test_task_yaml(tmp_path: Path) -> None:
    path = tmp_path / "task.yaml"
    path.write_text("degradation_R: 0.25\ndegradation_model: uniform\nfilter: observation\nR_max: 0.5\n")
    task = UASSepTask.DEFAULT.get_from_yaml(str(path))
    assert task.config["degradation_R"] == 0.25 and task.config["filter"] == "observation"
    assert task.config["normalize_observation"] is True
    assert task.task_config().stage_transforms()[1].stage.R_max == 0.5
    path.write_text("degradation_r: 0.25\n")
    with pytest.raises(ValueError, match="unknown uas_sep task config keys"):
        UASSepTask.DEFAULT.get_from_yaml(str(path))
    with pytest.raises(ValueError, match="discrete"):
        UASSepTask.DEFAULT.get_task().get_env_fun(1, True, 0, "cpu")


def test_example_smoke_mode(tmp_path: Path) -> None:
    module = load_example()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert module.main(["--smoke", "--algorithm", "mappo", "--out", str(tmp_path)]) == 0
    assert BenchMARLPolicy.load(tmp_path / "policy.pt").metadata["algorithm"] == "maskedmappo"
    report = (tmp_path / "evaluation.json").read_text()
    assert '"nmac_count"' in report
    assert list(tmp_path.glob("*/*/scalars/eval_episode_nmac_count_mean.csv"))


# ---------------------------------------------------------------------------- ownship frame, checkpoints
def _ownship_mappo(folder: Path, callbacks: list[Any], iters: int, restore_file: str | None = None) -> Experiment:
    """A small MAPPO experiment in the ownship frame that checkpoints at its end."""
    task = UASSepTask.DEFAULT.get_task({"scenario": SCENARIO, "observation_frame": "ownship"})
    model = MlpConfig.get_from_yaml()
    model.num_cells = [16]
    config = experiment_config(
        max_n_iters=iters, max_n_frames=None, on_policy_n_envs_per_worker=ENVS,
        on_policy_collected_frames_per_batch=ENVS * STEPS, on_policy_minibatch_size=160,
        on_policy_n_minibatch_iters=1, evaluation=False, save_folder=str(folder), create_json=False,
        checkpoint_at_end=True, restore_file=restore_file)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return Experiment(task=task, algorithm_config=mappo_config(normalize_advantage=True), model_config=model,
                          critic_model_config=model, seed=SEED, config=config, callbacks=callbacks)


def test_ownship_policy_reads_agent_observation_rows(tmp_path: Path) -> None:
    """What the BenchMARL actor sees in the ownship frame is agent_observation's map of the env's
    rows; the export applies the same map to physical rows and matches the actor."""
    from uas_sep_env.agent_observation import ObservationScale, agent_rows

    experiment = _ownship_mappo(tmp_path, [], iters=1)
    assert _transform_names(experiment.test_env)[-1] == "AgentObservation"

    def hold(td: TensorDict) -> TensorDict:
        return td.set(ACTION_KEY, torch.ones(td.get(OBSERVATION_KEY).shape[:-1], dtype=torch.long))

    task = experiment.task
    bare = task.get_env_fun(1, False, SEED, "cpu")()
    as_benchmarl_builds_it = TransformedEnv(bare, Compose(*task.get_env_transforms(bare)))
    seen = as_benchmarl_builds_it.rollout(40, hold).get(OBSERVATION_KEY)
    raw = task.get_env_fun(1, False, SEED, "cpu")().rollout(40, hold).get(OBSERVATION_KEY)
    layout = base_env(experiment.test_env).layout
    assert torch.equal(seen, agent_rows(raw, layout, "ownship", ObservationScale()))
    policy = export_policy(experiment)
    assert policy.frame == "ownship"
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        out = experiment.policy(TensorDict({OBSERVATION_KEY: seen[:, -1]}, batch_size=[1]))
    assert torch.allclose(policy.logits(raw[:, -1]), out.get(("agents", "logits")), atol=1e-5)
    experiment.close()


def test_budget_stop_writes_a_checkpoint_that_resumes(tmp_path: Path) -> None:
    """A run stopped by its wall-clock budget leaves a checkpoint; an experiment restored from it
    has the trained weights and counters and trains on."""
    from uas_sep_env.adapters.benchmarl import BudgetReached, WallClockBudget, final_checkpoint

    first = _ownship_mappo(tmp_path, [WallClockBudget(1e-3)], iters=5)
    with pytest.raises(BudgetReached), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        first.run()
    checkpoint = final_checkpoint(first)
    assert checkpoint.name == f"checkpoint_{ENVS * STEPS}.pt"
    assert (first.n_iters_performed, first.total_frames) == (1, ENVS * STEPS)
    trained = {k: v.clone() for k, v in first.losses["agents"].state_dict().items() if isinstance(v, torch.Tensor)}
    resumed = _ownship_mappo(tmp_path, [], iters=3, restore_file=str(checkpoint))
    assert (resumed.n_iters_performed, resumed.total_frames) == (1, ENVS * STEPS)
    state = resumed.losses["agents"].state_dict()
    assert all(torch.equal(state[k], v) for k, v in trained.items())
    (tmp_path / "fresh").mkdir()
    fresh = _ownship_mappo(tmp_path / "fresh", [], iters=1)
    assert not all(torch.equal(fresh.losses["agents"].state_dict()[k], v) for k, v in trained.items())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        resumed.run()
    assert (resumed.n_iters_performed, resumed.total_frames) == (3, 3 * ENVS * STEPS)
    assert final_checkpoint(resumed).name == f"checkpoint_{3 * ENVS * STEPS}.pt"
    fresh.close()


def test_example_replays_and_resumes(tmp_path: Path) -> None:
    """The example's run_config.json replays the run bit for bit; --resume goes on from its final
    checkpoint and records the segment."""
    import json

    module = load_example()
    first, replay = tmp_path / "first", tmp_path / "replay"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert module.main(["--smoke", "--algorithm", "mappo", "--frame", "ownship", "--iterations", "2",
                            "--out", str(first)]) == 0
        assert module.main(["--replay", str(first / "run_config.json"), "--out", str(replay)]) == 0
        a, b = (torch.load(d / "policy.pt", weights_only=True)["state_dict"] for d in (first, replay))
        assert all(torch.equal(a[k], b[k]) for k in a)
        assert module.main(["--resume", str(first), "--iterations", "4"]) == 0
    record = json.loads((first / "run_config.json").read_text())
    assert record["arguments"]["frame"] == "ownship" and len(record["segments"]) == 2
    resumed = BenchMARLPolicy.load(first / "policy.pt")
    assert resumed.metadata["iterations"] == 4 and resumed.metadata["resumed_from"].endswith("checkpoint_400.pt")
