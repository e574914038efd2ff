"""The BenchMARL-bound half of :mod:`uas_sep_env.adapters.benchmarl` (imported lazily from there; needs
BenchMARL 1.5 and torchrl 0.10/0.11, see ``tools/benchmarl_venv.sh``)."""

from __future__ import annotations

import functools
import importlib.metadata
import time
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import torch
import yaml
from benchmarl.algorithms import Ippo, IppoConfig, Mappo, MappoConfig
from benchmarl.environments import Task, TaskClass
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.experiment.callback import Callback
from benchmarl.models.mlp import MlpConfig
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Composite
from torchrl.envs import EnvBase, ObservationNorm, RewardSum, Transform, TransformedEnv
from torchrl.modules import MultiAgentMLP
from torchrl.objectives import ClipPPOLoss, LossModule, ValueEstimators

from uas_sep_env.adapters.benchmarl_env import (
    AgentObservation,
    BenchMARLPolicy,
    FlattenAgentInfo,
    PerAircraftDone,
    UASSepTaskConfig,
    base_env,
    build_mlp,
    cut_at_first_done,
    episode_records,
    make_env,
    observation_transform,
    summarize_episodes,
)
from uas_sep_env.keys import ACTIVE_KEY, AGENTS, COST_KEY, OBSERVATION_KEY, REWARD_KEY

__all__ = [
    "UASSepTask", "UASSepClass", "MaskedClipPPOLoss", "MaskedMappo", "MaskedMappoConfig", "MaskedIppo",
    "MaskedIppoConfig", "EpisodeMetricsCallback", "WallClockBudget", "BudgetReached", "final_checkpoint",
    "HoldBiasInit", "EvaluationHook", "mappo_config", "ippo_config", "experiment_config", "export_policy",
]


# ---------------------------------------------------------------------------- the task
class UASSepClass(TaskClass):
    """BenchMARL task over :class:`~uas_sep_env.UASSepTorchEnv` (one group ``"agents"`` of
    ``N`` flight slots, discrete speed codes). ``config`` is a
    :class:`~uas_sep_env.adapters.benchmarl.UASSepTaskConfig` as a dict."""

    def task_config(self) -> UASSepTaskConfig:
        """The validated config."""
        return UASSepTaskConfig.from_dict(self.config)

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None,
                    device: Any) -> Any:
        if continuous_actions:
            raise ValueError("the uas_sep task has discrete actions (speed codes 0/1/2) only")
        return functools.partial(make_env, self.task_config(), num_envs, seed, device)

    def supports_continuous_actions(self) -> bool:
        return False

    def supports_discrete_actions(self) -> bool:
        return True

    def max_steps(self, env: EnvBase) -> int:
        """Evaluation rollout length: ``max_steps`` of the config, else the scenario's time
        limit (1 s steps), so an evaluation episode is never cut before the traffic is done."""
        configured = self.task_config().max_steps
        if configured is not None:
            return configured
        return int(base_env(env).airspace.time_limit_s.max().item())

    def has_render(self, env: EnvBase) -> bool:
        return False

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return {AGENTS: [f"aircraft_{i}" for i in range(base_env(env).n_flights)]}

    def observation_spec(self, env: EnvBase) -> Composite:
        """``("agents", "observation")`` alone: the info group, the active mask and the
        per-aircraft done copies are not policy inputs."""
        spec = env.full_observation_spec_unbatched.clone()
        for key in list(spec.keys()):
            if key != AGENTS:
                del spec[key]
        for key in list(spec[AGENTS].keys()):
            if key != OBSERVATION_KEY[1]:
                del spec[AGENTS, key]
        return spec

    def info_spec(self, env: EnvBase) -> Composite | None:
        spec = env.full_observation_spec_unbatched.clone()
        return Composite({AGENTS: Composite({"info": spec[AGENTS, "info"]}, shape=spec[AGENTS].shape)})

    def state_spec(self, env: EnvBase) -> Composite | None:
        return None

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched

    @staticmethod
    def env_name() -> str:
        return "uas_sep"

    def get_env_transforms(self, env: EnvBase) -> list[Transform]:
        """:class:`PerAircraftDone`, :class:`FlattenAgentInfo`, then the observation map of
        ``observation_frame`` / ``normalize_observation``
        (:func:`~uas_sep_env.adapters.benchmarl.observation_transform`)."""
        out: list[Transform] = [PerAircraftDone(), FlattenAgentInfo()]
        observation = observation_transform(self.task_config(), env)
        if observation is not None:
            out.append(observation)
        return out

    def get_reward_sum_transform(self, env: EnvBase) -> Transform:
        """Running episode sums of both reward-spec entries: ``("agents", "episode_reward")``
        (what BenchMARL logs as the return) and ``("agents", "episode_cost")``. (BenchMARL's
        default pairs one reset key with each *group*, which fails with two reward keys.)"""
        keys = [REWARD_KEY, COST_KEY]
        return RewardSum(in_keys=keys, out_keys=[(AGENTS, "episode_reward"), (AGENTS, "episode_cost")],
                         reset_keys=["_reset"] * len(keys))

    @staticmethod
    def log_info(batch: TensorDictBase) -> dict[str, float]:
        """Episode metrics of the episodes that ended in a collection batch, as
        ``collection/episode/<metric>_mean`` (and ``collection/episode/episodes``)."""
        records = episode_records(batch)
        if not records:
            return {}
        out = {f"collection/episode/{k}_mean": mean for k, (mean, _) in summarize_episodes(records).items()}
        out["collection/episode/episodes"] = float(len(records))
        return out


class UASSepTask(Task):
    """BenchMARL task enum of the env: ``UASSepTask.DEFAULT.get_task(config)`` (config
    defaults: :class:`~uas_sep_env.adapters.benchmarl.UASSepTaskConfig`)."""

    DEFAULT = None

    @staticmethod
    def associated_class() -> type[UASSepClass]:
        return UASSepClass

    def get_task(self, config: dict[str, Any] | None = None) -> UASSepClass:
        """The task with ``config`` validated and completed with the defaults of
        :class:`~uas_sep_env.adapters.benchmarl.UASSepTaskConfig` (``None``: all defaults)."""
        return UASSepClass(name=self.name, config=UASSepTaskConfig.from_dict(config).to_dict())

    def get_from_yaml(self, path: str | None = None) -> UASSepClass:
        """The task from a yaml file of :class:`UASSepTaskConfig` keys (``None``: defaults)."""
        config: dict[str, Any] = {}
        if path is not None:
            loaded = yaml.safe_load(Path(path).read_text())
            if loaded is not None and not isinstance(loaded, dict):
                raise ValueError(f"{path} must hold a mapping of task config keys")
            config = {k: v for k, v in (loaded or {}).items() if k != "defaults"}
        return self.get_task(config=UASSepTaskConfig.from_dict(config).to_dict())


# ---------------------------------------------------------------------------- masked PPO
class MaskedClipPPOLoss(ClipPPOLoss):
    """:class:`~torchrl.objectives.ClipPPOLoss` whose loss terms are means over the active
    aircraft-steps only.

    Every ``loss_*`` entry ``(mb, N)`` is reduced as ``sum(loss * m) / max(sum(m), 1)`` with
    ``m = tensordict[mask_key]`` ``(mb, N, 1)`` (the aircraft was flying when it acted), so
    empty slots neither add gradient nor shrink it. ``active_fraction`` is logged.
    ``clip_fraction``, ``entropy`` and ``kl_approx`` stay TorchRL's unmasked diagnostics.

    Args:
        mask_key: The per-agent bool mask.
        normalize_advantage: Standardise the advantage over the active entries of each
            minibatch (TorchRL's own option would include the empty slots).
        Others: as for :class:`~torchrl.objectives.ClipPPOLoss` (``reduction`` is forced
        to ``"none"`` internally).
    """

    def __init__(self, *args: Any, mask_key: Any = ACTIVE_KEY, normalize_advantage: bool = False,
                 **kwargs: Any) -> None:
        kwargs["reduction"] = "none"
        kwargs["normalize_advantage"] = False
        super().__init__(*args, **kwargs)
        self.mask_key = mask_key
        self.masked_normalize_advantage = bool(normalize_advantage)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        mask = tensordict.get(self.mask_key).bool()
        weights = mask.reshape(mask.shape[:-1]) if mask.shape[-1] == 1 else mask
        if self.masked_normalize_advantage:
            advantage = tensordict.get(self.tensor_keys.advantage, None)
            if advantage is None:
                raise KeyError(f"normalize_advantage needs {self.tensor_keys.advantage} in the batch "
                               "(BenchMARL's process_batch computes it)")
            m = weights.reshape(advantage.shape)
            values = advantage[m]
            if values.numel() > 1:
                tensordict = tensordict.clone(False)
                standard = (advantage - values.mean()) / (values.std() + 1e-8)
                tensordict.set(self.tensor_keys.advantage, torch.where(m, standard, torch.zeros_like(standard)))
        out = super().forward(tensordict)
        w = weights.to(torch.float32)
        denominator = w.sum().clamp_min(1.0)
        for key in list(out.keys()):
            if isinstance(key, str) and key.startswith("loss_"):
                value = out.get(key)
                if value.numel() != w.numel():
                    raise RuntimeError(f"{key} has shape {tuple(value.shape)}, expected one entry per "
                                       f"(sample, agent) {tuple(w.shape)}")
                out.set(key, (value.reshape(w.shape) * w.to(value.dtype)).sum() / denominator.to(value.dtype))
        out.set("active_fraction", w.mean().detach())
        return out


def _masked_loss(algorithm: Any, group: str, policy_for_loss: TensorDictModule) -> LossModule:
    """BenchMARL's PPO loss (same arguments and keys as ``Mappo._get_loss``), masked."""
    loss = MaskedClipPPOLoss(
        actor=policy_for_loss,
        critic=algorithm.get_critic(group),
        clip_epsilon=algorithm.clip_epsilon,
        entropy_coeff=algorithm.entropy_coef,
        critic_coeff=algorithm.critic_coef,
        loss_critic_type=algorithm.loss_critic_type,
        mask_key=(group, "active"),
        normalize_advantage=algorithm.normalize_advantage,
    )
    loss.set_keys(
        reward=(group, "reward"),
        action=(group, "action"),
        done=(group, "done"),
        terminated=(group, "terminated"),
        advantage=(group, "advantage"),
        value_target=(group, "value_target"),
        value=(group, "state_value"),
        sample_log_prob=(group, "log_prob"),
    )
    # A critic that gathers its flying rows (boolean indexing) cannot run under vmap: its GAE calls
    # it on the root and next states in turn (same values); BenchMARL's MLP keeps TorchRL's vmap.
    vmap = getattr(algorithm.critic_model_config, "supports_vmap", True)
    loss.make_value_estimator(ValueEstimators.GAE, gamma=algorithm.experiment_config.gamma, lmbda=algorithm.lmbda,
                              **({} if vmap else {"deactivate_vmap": True}))
    return loss


class MaskedMappo(Mappo):
    """BenchMARL MAPPO with :class:`MaskedClipPPOLoss` (mask ``(group, "active")``)."""

    def __init__(self, normalize_advantage: bool = False, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.normalize_advantage = normalize_advantage

    def _get_loss(self, group: str, policy_for_loss: TensorDictModule, continuous: bool) -> tuple[LossModule, bool]:
        return _masked_loss(self, group, policy_for_loss), False


class MaskedIppo(Ippo):
    """BenchMARL IPPO with :class:`MaskedClipPPOLoss` (mask ``(group, "active")``)."""

    def __init__(self, normalize_advantage: bool = False, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.normalize_advantage = normalize_advantage

    def _get_loss(self, group: str, policy_for_loss: TensorDictModule, continuous: bool) -> tuple[LossModule, bool]:
        return _masked_loss(self, group, policy_for_loss), False


@dataclass
class MaskedMappoConfig(MappoConfig):
    """:class:`~benchmarl.algorithms.MappoConfig` plus ``normalize_advantage`` (masked)."""

    normalize_advantage: bool = False

    @staticmethod
    def associated_class() -> type[MaskedMappo]:
        return MaskedMappo


@dataclass
class MaskedIppoConfig(IppoConfig):
    """:class:`~benchmarl.algorithms.IppoConfig` plus ``normalize_advantage`` (masked)."""

    normalize_advantage: bool = False

    @staticmethod
    def associated_class() -> type[MaskedIppo]:
        return MaskedIppo


def _from_yaml(base: Any, masked: type, overrides: dict[str, Any]) -> Any:
    values = dict(base.get_from_yaml().__dict__)
    known = {f.name for f in fields(masked)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(f"unknown {masked.__name__} fields {unknown}; known: {sorted(known)}")
    values.update(overrides)
    return masked(**values)


def mappo_config(**overrides: Any) -> MaskedMappoConfig:
    """BenchMARL's MAPPO yaml defaults, masked, with ``overrides`` (field names of
    :class:`MaskedMappoConfig`)."""
    return _from_yaml(MappoConfig, MaskedMappoConfig, overrides)


def ippo_config(**overrides: Any) -> MaskedIppoConfig:
    """BenchMARL's IPPO yaml defaults, masked, with ``overrides``."""
    return _from_yaml(IppoConfig, MaskedIppoConfig, overrides)


def experiment_config(**overrides: Any) -> ExperimentConfig:
    """BenchMARL's experiment yaml defaults with ``loggers=["csv"]`` and ``render=False``
    (wandb is not installed by the recipe; the env does not render in BenchMARL), then
    ``overrides`` (field names of :class:`~benchmarl.experiment.ExperimentConfig`)."""
    config = ExperimentConfig.get_from_yaml()
    values = {"loggers": ["csv"], "render": False, **overrides}
    known = {f.name for f in fields(ExperimentConfig)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"unknown ExperimentConfig fields {unknown}")
    for key, value in values.items():
        setattr(config, key, value)
    return config


# ---------------------------------------------------------------------------- evaluation metrics
class EpisodeMetricsCallback(Callback):
    """Logs the episode statistics of every BenchMARL evaluation.

    For each evaluation rollout (cut at its first root done, as BenchMARL's logger does) the
    root ``("next", "info")`` entries at that step give one episode record; their means and
    standard errors go to the experiment's loggers as ``eval/episode/<metric>_mean`` /
    ``_se`` (CSV: ``eval_episode_<metric>_mean.csv``), with ``eval/episode/episodes`` and
    ``eval/episode/unfinished`` (rollouts with no done: ``max_steps`` shorter than an
    episode). Each evaluation is also kept in :attr:`evaluations`.
    """

    def __init__(self) -> None:
        super().__init__()
        self.evaluations: list[dict[str, Any]] = []

    def __getstate__(self) -> dict[str, Any]:  # BenchMARL pickles callbacks into config.pkl
        state = dict(self.__dict__)
        state["experiment"] = None
        state["evaluations"] = []
        return state

    def on_evaluation_end(self, rollouts: list[TensorDictBase]) -> None:
        records: list[dict[str, float]] = []
        unfinished = 0
        for rollout in rollouts:
            ended = episode_records(cut_at_first_done(rollout))
            if ended:
                records.append(ended[0])
            else:
                unfinished += 1
        summary = summarize_episodes(records)
        experiment = self.experiment
        self.evaluations.append({"iteration": experiment.n_iters_performed, "total_frames": experiment.total_frames,
                                 "episodes": len(records), "unfinished": unfinished, "summary": summary,
                                 "records": records})
        to_log: dict[str, float] = {"eval/episode/episodes": float(len(records)),
                                    "eval/episode/unfinished": float(unfinished)}
        for name, (mean, se) in summary.items():
            to_log[f"eval/episode/{name}_mean"] = mean
            to_log[f"eval/episode/{name}_se"] = se
        experiment.logger.log(to_log, step=experiment.n_iters_performed)


class EvaluationHook(Callback):
    """Calls ``hook(experiment, evaluation)`` after every BenchMARL evaluation, with the
    record that ``metrics`` (an :class:`EpisodeMetricsCallback` listed *before* this one)
    kept of it; e.g. to keep the best-screened actors (``examples/benchmarl_mappo.py
    --keep-best``). Pickled (BenchMARL's ``config.pkl``) without its hook and metrics, which
    belong to the run, not to its configuration."""

    def __init__(self, metrics: EpisodeMetricsCallback, hook: Callable[[Experiment, dict[str, Any]], None]) -> None:
        super().__init__()
        self.metrics, self.hook = metrics, hook

    def __getstate__(self) -> dict[str, Any]:
        return {"experiment": None}

    def on_evaluation_end(self, rollouts: list[TensorDictBase]) -> None:
        self.hook(self.experiment, self.metrics.evaluations[-1])


class BudgetReached(Exception):  # noqa: N818 - a control-flow signal, not an error
    """Raised by :class:`WallClockBudget` to end ``Experiment.run`` (BenchMARL stops on
    iterations or frames only). ``run`` closes the experiment and re-raises it; the trained
    modules stay usable (e.g. :func:`export_policy`)."""


class WallClockBudget(Callback):
    """Stop training once ``budget_s`` seconds (monotonic clock, from the experiment's setup)
    have passed, checked after each iteration's optimisation (so the last iteration is
    complete; its evaluation, if one was due, is skipped).

    With the experiment's ``checkpoint_at_end`` the run's final checkpoint is written first,
    as BenchMARL writes one when its iterations run out (``<experiment
    folder>/checkpoints/checkpoint_<frames>.pt``, resumable with ``restore_file``); the
    stopped iteration counts as performed (its optimisation is done), so a resumed run goes
    on with the next one.

    Usage: ``try: experiment.run() except BudgetReached: pass``;
    :func:`final_checkpoint` gives the file.
    """

    def __init__(self, budget_s: float) -> None:
        super().__init__()
        if not budget_s > 0:
            raise ValueError(f"budget_s must be > 0, got {budget_s!r}")
        self.budget_s = float(budget_s)
        self.start = float("nan")

    def on_setup(self) -> None:
        self.start = time.monotonic()

    def on_train_end(self, training_td: TensorDictBase, group: str) -> None:
        if time.monotonic() - self.start < self.budget_s:
            return
        experiment = self.experiment
        if experiment.config.checkpoint_at_end:
            experiment.n_iters_performed += 1
            experiment._save_experiment()  # BenchMARL's own checkpoint writer (no public one)
        raise BudgetReached(f"wall-clock budget of {self.budget_s:.0f} s reached")


def final_checkpoint(experiment: Experiment) -> Path:
    """The last checkpoint ``experiment`` wrote (BenchMARL's at the end of its iterations, or
    :class:`WallClockBudget`'s); ``FileNotFoundError`` if it wrote none (``checkpoint_at_end``
    off)."""
    files = list(experiment._checkpointed_files)
    if not files or not files[-1].is_file():
        raise FileNotFoundError(f"experiment {experiment.name} wrote no checkpoint; set checkpoint_at_end=True")
    return Path(files[-1])


class HoldBiasInit(Callback):
    """Start the shared MLP actor near *hold*: last layer's weights scaled by ``0.01`` and
    its bias ``(0, hold_bias, 0)``, as the package's own PPO initialises its actor (an
    untrained policy then mostly flies straight instead of changing speed at random)."""

    def __init__(self, hold_bias: float = 3.0) -> None:
        super().__init__()
        self.hold_bias = float(hold_bias)

    def on_setup(self) -> None:
        actor = self.experiment.group_policies[AGENTS]
        mlps = [m for m in actor.modules() if isinstance(m, MultiAgentMLP)]
        if len(mlps) != 1:
            raise RuntimeError(f"HoldBiasInit expects one MultiAgentMLP in the actor, found {len(mlps)}")
        # A copy holding the same parameter tensors (edited in place below); copy=False would
        # leave them registered on the MLP's template net, which a checkpoint then fails to load.
        net = mlps[0].get_stateful_net(copy=True)
        last = [m for m in net.modules() if isinstance(m, nn.Linear)][-1]
        if last.out_features != 3:
            raise RuntimeError(f"HoldBiasInit expects 3 logits, the actor has {last.out_features}")
        with torch.no_grad():
            last.weight.mul_(0.01)
            last.bias.copy_(torch.tensor([0.0, self.hold_bias, 0.0], dtype=last.bias.dtype))
        if not self.experiment.config.collect_with_grad:
            self.experiment.collector.update_policy_weights_()


# ---------------------------------------------------------------------------- export
def _versions() -> dict[str, str]:
    out = {}
    for name in ("benchmarl", "torchrl", "tensordict", "torch"):
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "unknown"
    return out


def _find_scaling(env: EnvBase) -> tuple[str, torch.Tensor | None]:
    """``(frame, divisors)`` of the policy-side observation map in ``env``'s transforms:
    an :class:`AgentObservation` (its frame and divisors) or the world frame's
    ``ObservationNorm`` (``1 / scale``); ``("world", None)`` if there is none."""
    inner: Any = env
    while isinstance(inner, TransformedEnv):
        transforms = list(inner.transform) if hasattr(inner.transform, "__iter__") else [inner.transform]
        for t in transforms:
            if isinstance(t, AgentObservation):
                return t.frame, t.divisors()
            if isinstance(t, ObservationNorm) and list(t.in_keys) == [OBSERVATION_KEY]:
                if not bool((t.loc == 0).all()):
                    raise ValueError("the observation scaling has a non-zero offset; cannot export")
                return "world", 1.0 / t.scale.detach().cpu().reshape(-1)
        inner = inner.base_env
    return "world", None


def export_policy(experiment: Experiment, path: str | Path | None = None,
                  metadata: dict[str, Any] | None = None) -> BenchMARLPolicy:
    """The experiment's shared MLP actor as a :class:`~uas_sep_env.adapters.benchmarl.BenchMARLPolicy`
    (plain ``nn.Sequential`` plus the observation scale), saved to ``path`` if given.

    Requires an MLP model with ``share_policy_params=True`` (one network for every aircraft,
    as the slots are interchangeable) and discrete actions.

    Args:
        experiment: A BenchMARL experiment on :class:`UASSepClass`.
        path: Optional ``.pt`` destination (weights-only).
        metadata: Extra JSON-like metadata merged into the defaults (algorithm, versions,
            task / algorithm / model config, seed, frames, iterations, training time).
    """
    if not isinstance(experiment.task, UASSepClass):
        raise TypeError(f"export_policy needs an experiment on the uas_sep task, got {experiment.task!r}")
    if not isinstance(experiment.model_config, MlpConfig):
        raise TypeError(f"export_policy supports MlpConfig actors, got {type(experiment.model_config).__name__}")
    if not experiment.config.share_policy_params:
        raise ValueError("export_policy needs share_policy_params=True (one actor for every aircraft)")
    if experiment.model_config.norm_class is not None:
        raise ValueError("export_policy does not support MLP normalisation layers (norm_class)")
    actor = experiment.group_policies[AGENTS]
    mlps = [m for m in actor.modules() if isinstance(m, MultiAgentMLP)]
    if len(mlps) != 1:
        raise RuntimeError(f"expected one MultiAgentMLP in the actor, found {len(mlps)}")
    stateful = mlps[0].get_stateful_net()
    linears = [m for m in stateful.modules() if isinstance(m, nn.Linear)]
    sizes = [linears[0].in_features, *[m.out_features for m in linears]]
    activation = experiment.model_config.activation_class
    name = activation.__name__ if isinstance(activation, type) else str(activation).rsplit(".", 1)[-1]
    network = build_mlp(sizes, name)
    with torch.no_grad():
        for target, source in zip([m for m in network if isinstance(m, nn.Linear)], linears, strict=True):
            target.weight.copy_(source.weight)
            target.bias.copy_(source.bias)
    env = base_env(experiment.test_env)
    frame, scale = _find_scaling(experiment.test_env)
    if scale is None:
        scale = torch.ones(env.layout.size)
    task_config = dict(experiment.task.config)
    if task_config.get("scenario") is not None and not isinstance(task_config["scenario"], str):
        task_config["scenario"] = repr(task_config["scenario"])
    info = {
        "algorithm": experiment.algorithm_name,
        "versions": _versions(),
        "seed": experiment.seed,
        "task_config": task_config,
        "model": {"num_cells": list(experiment.model_config.num_cells), "activation": name},
        "algorithm_config": {k: v for k, v in experiment.algorithm_config.__dict__.items()
                             if isinstance(v, int | float | str | bool) or v is None},
        "total_frames": int(experiment.total_frames),
        "iterations": int(experiment.n_iters_performed),
        "training_time_s": float(experiment.total_time),
        **(metadata or {}),
    }
    policy = BenchMARLPolicy(network, scale, env.layout, info, frame=frame)
    if path is not None:
        policy.save(path)
    return policy
