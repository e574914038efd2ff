"""PPO training of the shared attention policy with TorchRL.

One iteration: a :class:`torchrl.collectors.Collector` steps ``num_envs`` batched
airspaces for ``rollout_steps`` steps with the stochastic actor; GAE (per-aircraft
``done``/``terminated``, so an aircraft's trajectory ends at its arrival without resetting
the row) gives advantages over ``(B, T, N)``; the active aircraft-steps are then flattened
into one batch (inactive slots never enter the loss) and :class:`ClipPPOLoss` is optimised
for a few epochs of minibatches. Every ``eval_every`` iterations the deterministic policy
flies the fixed default scenario; the best evaluation so far is checkpointed as
``best.pt``, the latest as ``last.pt``. Outputs in ``out_dir``: ``metrics.csv`` (one row an
iteration), ``best.pt``, ``last.pt``, ``run.json`` (config, seed, steps, wall time, final
evaluation) and ``training_curve.png``.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch.distributions import Categorical
from torchrl.collectors import Collector
from torchrl.envs import Compose, TransformedEnv
from torchrl.modules import ProbabilisticActor
from torchrl.objectives import ClipPPOLoss, ValueEstimators
from tqdm.auto import tqdm

from uas_sep_env.baselines.network import ActiveRows, AttentionNetwork
from uas_sep_env.baselines.ppo import PPOPolicy, load_checkpoint, make_networks, save_checkpoint
from uas_sep_env.envs.torchrl_env import UASSepTorchEnv
from uas_sep_env.evaluation import evaluate
from uas_sep_env.keys import (
    ACTION_KEY,
    ACTIVE_KEY,
    AGENT_DONE_KEY,
    AGENT_TERMINATED_KEY,
    AGENTS,
    INFO,
    OBSERVATION_KEY,
    REWARD_KEY,
)
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.reward import SeparationReward
from uas_sep_env.scenario import Scenario
from uas_sep_env.scenario_generator import RandomScenarios
from uas_sep_env.training.shaping import MixedScenarios
from uas_sep_env.validation import (
    check_choice,
    check_nonnegative,
    check_positive,
    check_unit_interval,
)

__all__ = ["TrainConfig", "TrainResult", "train", "plot_training_curve"]

logger = logging.getLogger(__name__)

LOGITS = (AGENTS, "logits")
LOG_PROB = (AGENTS, "action_log_prob")
VALUE = (AGENTS, "state_value")
ADVANTAGE = (AGENTS, "advantage")
TARGET = (AGENTS, "value_target")


@dataclass(frozen=True)
class TrainConfig:
    """PPO training configuration (all durations in seconds, all counts ints).

    Args:
        seed: Seeds network initialisation, action sampling and the training traffic.
        num_envs: Airspaces stepped together (B).
        rollout_steps: Steps per airspace per iteration (T); a batch is ``B * T`` frames.
        iterations: Upper bound on PPO iterations.
        max_wall_time_s: Stop after this much training wall time (``None``: no limit).
        learning_rate, gamma, gae_lambda, clip_epsilon, entropy_coef, critic_coef: PPO.
        epochs: Passes over each batch; minibatch_size: aircraft-steps per gradient step.
        max_grad_norm: Gradient clipping.
        embed_dim, num_heads: Network size.
        fixed_scenario_fraction: Share of training episodes that fly the default scenario;
            the rest are drawn from :class:`RandomScenarios` (diversity).
        nmac_entry_penalty, slow_flight_weight, fast_flight_weight: The training reward's
            one-off NMAC penalty and off-cruise weights (see
            :class:`~uas_sep_env.reward.SeparationReward`; its other terms keep their
            defaults). Evaluation always scores with the env's own statistics.
        init_checkpoint: ``None`` starts from fresh networks (``hold_bias`` sets the actor's
            initial preference for *hold*); a checkpoint path warm-starts actor and critic
            from it (``embed_dim``/``num_heads`` must match it).
        degradation_r: ``None`` trains on nominal observations; a value in [0, 1] trains
            under ``uas_sep_env.filters.GNSSDegradationTransform(R=degradation_r, model=...)``.
        degradation_model: ``"deterministic"``, ``"probabilistic"`` or ``"uniform"``.
        eval_every: Evaluate every this many iterations; eval_episodes: episodes per check.
        eval_seed: First traffic seed of the periodic checks (kept apart from benchmark seeds).
        final_eval_episodes: Episodes of the closing evaluation of ``best.pt`` (0 skips it).
        num_threads: ``torch.set_num_threads`` for the run.
        out_dir: Output folder.
        progress: Show tqdm bars.
    """

    seed: int = 0
    num_envs: int = 64
    rollout_steps: int = 32
    iterations: int = 10_000
    max_wall_time_s: float | None = 45 * 60.0
    learning_rate: float = 5e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_epsilon: float = 0.2
    entropy_coef: float = 0.001
    critic_coef: float = 0.5
    epochs: int = 2
    minibatch_size: int = 8192
    max_grad_norm: float = 1.0
    embed_dim: int = 64
    num_heads: int = 4
    fixed_scenario_fraction: float = 0.5
    nmac_entry_penalty: float = 30.0
    slow_flight_weight: float = 0.03
    fast_flight_weight: float = 0.015
    hold_bias: float = 3.0
    init_checkpoint: str | None = None
    degradation_r: float | None = None
    degradation_model: str = "deterministic"
    eval_every: int = 10
    eval_episodes: int = 10
    eval_seed: int = 1_000_000
    final_eval_episodes: int = 100
    num_threads: int = 1
    out_dir: str = "outputs/train"
    progress: bool = True

    def __post_init__(self) -> None:
        for name in (
            "num_envs",
            "rollout_steps",
            "iterations",
            "epochs",
            "minibatch_size",
            "embed_dim",
            "num_heads",
            "eval_every",
            "eval_episodes",
            "num_threads",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}")
        for name in ("seed", "eval_seed", "final_eval_episodes"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"{name} must be an int >= 0, got {value!r}")
        for name in ("learning_rate", "clip_epsilon", "max_grad_norm"):
            check_positive(getattr(self, name), name)
        for name in (
            "entropy_coef",
            "critic_coef",
            "nmac_entry_penalty",
            "slow_flight_weight",
            "fast_flight_weight",
            "hold_bias",
        ):
            check_nonnegative(getattr(self, name), name)
        for name in ("gamma", "gae_lambda", "fixed_scenario_fraction"):
            check_unit_interval(getattr(self, name), name)
        if self.max_wall_time_s is not None:
            check_positive(self.max_wall_time_s, "max_wall_time_s")
        if self.degradation_r is not None:
            check_unit_interval(self.degradation_r, "degradation_r")
        check_choice(
            self.degradation_model,
            "degradation_model",
            ("deterministic", "probabilistic", "uniform"),
        )
        if self.init_checkpoint is not None and (
            not isinstance(self.init_checkpoint, str) or not self.init_checkpoint
        ):
            raise ValueError(
                f"init_checkpoint must be None or a checkpoint path string, got {self.init_checkpoint!r}"
            )
        if not isinstance(self.out_dir, str) or not self.out_dir:
            raise ValueError(f"out_dir must be a non-empty path string, got {self.out_dir!r}")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """Build from plain data; unknown keys are a ``TypeError``."""
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise TypeError(f"unknown TrainConfig keys {sorted(unknown)}; known: {sorted(known)}")
        return cls(**data)


@dataclass(frozen=True)
class TrainResult:
    """Where a run's outputs are, and what it did."""

    out_dir: Path
    best_checkpoint: Path
    last_checkpoint: Path
    iterations: int
    frames: int
    wall_time_s: float
    final_evaluation: dict[str, Any] | None


def training_reward(config: TrainConfig) -> SeparationReward:
    """The reward the policy is trained on: the default :class:`SeparationReward` plus the
    config's NMAC-entry and off-cruise terms."""
    return SeparationReward(
        nmac_entry_penalty=config.nmac_entry_penalty,
        slow_flight_weight=config.slow_flight_weight,
        fast_flight_weight=config.fast_flight_weight,
    )


def _make_env(config: TrainConfig, scenario: Any) -> TransformedEnv:
    base = UASSepTorchEnv(
        num_envs=config.num_envs,
        scenario=scenario,
        seed=config.seed,
        validate_actions=False,
        reward_fn=training_reward(config),
    )
    transforms = []
    if config.degradation_r is not None:
        try:
            from uas_sep_env.filters import GNSSDegradationTransform  # type: ignore[attr-defined]
        except ImportError as exc:
            raise ImportError(
                "training under degradation needs uas_sep_env.filters."
                "GNSSDegradationTransform, which this installation lacks"
            ) from exc
        transforms.append(
            GNSSDegradationTransform(config.degradation_r, model=config.degradation_model)
        )
    return TransformedEnv(base, Compose(*transforms))


def _score(summary: dict[str, tuple[float, float]]) -> float:
    """Checkpoint-selection score (lower is better): NMACs, plus heavy costs for missing the
    completion and delay targets."""
    nmac = summary["nmac_count"][0]
    done = summary["completed_fraction"][0]
    delay = summary["mean_delay_fraction"][0]
    return nmac + 100.0 * max(0.0, 0.99 - done) + 10.0 * max(0.0, delay - 0.10)


def train(
    config: TrainConfig | None = None,
    scenario: Scenario | Any | None = None,
    eval_scenario: Scenario | None = None,
) -> TrainResult:
    """Train the attention policy with PPO; see the module docstring for the outputs.

    Args:
        config: :class:`TrainConfig` (default values if ``None``).
        scenario: Training scenario or source (default: :class:`MixedScenarios` of the
            default scenario and :class:`RandomScenarios`, per ``fixed_scenario_fraction``).
        eval_scenario: Scenario of the periodic and final evaluations (default scenario).
    """
    config = config if config is not None else TrainConfig()
    if not isinstance(config, TrainConfig):
        raise TypeError(f"config must be a TrainConfig, got {type(config).__name__}")
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(config.num_threads)
    try:
        with torch.random.fork_rng():
            torch.manual_seed(config.seed)
            return _train(config, scenario, eval_scenario)
    finally:
        torch.set_num_threads(previous_threads)


def _train(config: TrainConfig, scenario: Any, eval_scenario: Scenario | None) -> TrainResult:
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if scenario is None:
        scenario = MixedScenarios(RandomScenarios(), fixed_fraction=config.fixed_scenario_fraction)
    env = _make_env(config, scenario)
    layout = env.base_env.layout
    actor_net, critic_net = _initial_networks(config, layout)
    actor = ProbabilisticActor(
        TensorDictModule(ActiveRows(actor_net), in_keys=[OBSERVATION_KEY, ACTIVE_KEY], out_keys=[LOGITS]),
        in_keys={"logits": LOGITS},
        out_keys=[ACTION_KEY],
        distribution_class=Categorical,
        return_log_prob=True,
        log_prob_key=LOG_PROB,
    )
    # Values are only needed at active rows: bootstrapping never reads an inactive next state
    # (an aircraft's last transition is its arrival, which is terminal).
    critic = TensorDictModule(ActiveRows(critic_net), in_keys=[OBSERVATION_KEY, ACTIVE_KEY], out_keys=[VALUE])
    loss = ClipPPOLoss(
        actor,
        critic,
        clip_epsilon=config.clip_epsilon,
        entropy_coeff=config.entropy_coef,
        critic_coeff=config.critic_coef,
        loss_critic_type="smooth_l1",
        normalize_advantage=False,
    )
    loss.set_keys(
        reward=REWARD_KEY,
        action=ACTION_KEY,
        sample_log_prob=LOG_PROB,
        value=VALUE,
        done=AGENT_DONE_KEY,
        terminated=AGENT_TERMINATED_KEY,
        advantage=ADVANTAGE,
        value_target=TARGET,
    )
    loss.make_value_estimator(
        ValueEstimators.GAE, gamma=config.gamma, lmbda=config.gae_lambda, deactivate_vmap=True
    )
    optimiser = torch.optim.Adam(loss.parameters(), lr=config.learning_rate)
    frames_per_batch = config.num_envs * config.rollout_steps
    collector = Collector(
        env,
        actor,
        frames_per_batch=frames_per_batch,
        total_frames=-1,
        auto_register_policy_transforms=False,
    )

    metrics_path = out / "metrics.csv"
    columns = [
        "iteration",
        "frames",
        "aircraft_steps",
        "wall_time_s",
        "reward_per_aircraft_step",
        "loss_objective",
        "loss_critic",
        "loss_entropy",
        "entropy",
        "train_episodes",
        "train_nmac_per_episode",
        "eval_nmac_per_episode",
        "eval_nmac_se",
        "eval_completed_fraction",
        "eval_delay_fraction",
        "eval_speed_changes",
    ]
    best_path, last_path = out / "best.pt", out / "last.pt"
    best_score = math.inf
    start = time.monotonic()
    frames = 0
    iteration = 0
    bar = tqdm(total=config.iterations, desc="train", unit="it", disable=not config.progress)
    config_dict = asdict(config)
    with metrics_path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        for data in collector:
            iteration += 1
            frames += frames_per_batch
            row: dict[str, Any] = {c: "" for c in columns}
            row.update(_update(config, loss, optimiser, data))
            row.update(iteration=iteration, frames=frames)
            ended = data.get(("next", "done")).squeeze(-1)
            if bool(ended.any()):
                row["train_episodes"] = int(ended.sum())
                row["train_nmac_per_episode"] = float(
                    data.get(("next", INFO, "nmac_count"))[ended].float().mean()
                )
            elapsed = time.monotonic() - start
            out_of_time = config.max_wall_time_s is not None and elapsed >= config.max_wall_time_s
            last = iteration >= config.iterations or out_of_time
            if iteration % config.eval_every == 0 or last:
                policy = PPOPolicy(actor_net, critic_net, deterministic=True)
                result = evaluate(
                    policy,
                    episodes=config.eval_episodes,
                    seed=config.eval_seed,
                    scenario=eval_scenario,
                    num_envs=config.eval_episodes,
                    progress=False,
                )
                actor_net.train()
                critic_net.train()
                summary = result.summary()
                row.update(
                    eval_nmac_per_episode=summary["nmac_count"][0],
                    eval_nmac_se=summary["nmac_count"][1],
                    eval_completed_fraction=summary["completed_fraction"][0],
                    eval_delay_fraction=summary["mean_delay_fraction"][0],
                    eval_speed_changes=summary["speed_changes"][0],
                )
                extra = {
                    "config": config_dict,
                    "iteration": iteration,
                    "frames": frames,
                    "wall_time_s": time.monotonic() - start,
                    "eval": {k: list(v) for k, v in summary.items()},
                }
                save_checkpoint(last_path, actor_net, critic_net, extra=extra)
                score = _score(summary)
                if score <= best_score:
                    best_score = score
                    save_checkpoint(best_path, actor_net, critic_net, extra=extra)
                logger.info(
                    "iteration %d: eval NMAC %.2f, completed %.3f, delay %.3f",
                    iteration,
                    summary["nmac_count"][0],
                    summary["completed_fraction"][0],
                    summary["mean_delay_fraction"][0],
                )
            row["wall_time_s"] = time.monotonic() - start
            writer.writerow(row)
            fh.flush()
            bar.update(1)
            bar.set_postfix(
                r=f"{row['reward_per_aircraft_step']:.4f}",
                nmac=row["train_nmac_per_episode"] or "-",
            )
            if last:
                break
    bar.close()
    collector.shutdown()
    wall = time.monotonic() - start
    final = None
    if config.final_eval_episodes > 0:
        best = PPOPolicy.load(best_path)
        result = evaluate(
            best,
            episodes=config.final_eval_episodes,
            seed=0,
            scenario=eval_scenario,
            num_envs=min(50, config.final_eval_episodes),
            progress=config.progress,
        )
        final = {
            "episodes": config.final_eval_episodes,
            "seed": 0,
            "summary": {k: list(v) for k, v in result.summary().items()},
        }
        result.to_csv(out / "final_evaluation.csv")
    run = {
        "config": config_dict,
        "seed": config.seed,
        "iterations": iteration,
        "frames": frames,
        "aircraft_steps_note": "frames count batch-row steps (each holds up to N aircraft)",
        "wall_time_s": wall,
        "best_score": best_score,
        "final_evaluation": final,
    }
    (out / "run.json").write_text(json.dumps(_json_safe(run), indent=2))
    try:
        plot_training_curve(metrics_path, out / "training_curve.png")
    except ImportError:
        logger.warning("matplotlib is not installed; skipping the training-curve plot")
    return TrainResult(out, best_path, last_path, iteration, frames, wall, final)


def _initial_networks(
    config: TrainConfig, layout: ObservationLayout
) -> tuple[AttentionNetwork, AttentionNetwork]:
    """Fresh actor and critic, or the ones of ``config.init_checkpoint`` (in training mode)."""
    if config.init_checkpoint is None:
        return make_networks(layout, config.embed_dim, config.num_heads, hold_bias=config.hold_bias)
    actor, critic, _ = load_checkpoint(config.init_checkpoint, layout)
    if critic is None:
        raise ValueError(f"init_checkpoint {config.init_checkpoint} holds no critic to warm-start from")
    if (actor.embed_dim, actor.num_heads) != (config.embed_dim, config.num_heads):
        raise ValueError(
            f"init_checkpoint has embed_dim={actor.embed_dim}, num_heads={actor.num_heads}; "
            f"the config asks for {config.embed_dim}, {config.num_heads}"
        )
    return actor.train(), critic.train()


def _json_safe(value: Any) -> Any:
    """NaN/inf -> None, recursively, so the JSON is strict (NaN is not valid JSON)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def _update(
    config: TrainConfig, loss: ClipPPOLoss, optimiser: torch.optim.Optimizer, data: TensorDict
) -> dict[str, float]:
    """GAE over ``(B, T, N)``, then PPO epochs over the flattened active aircraft-steps."""
    with torch.no_grad():
        loss.value_estimator(
            data, params=loss.critic_network_params, target_params=loss.target_critic_network_params
        )
    agents = data.get(AGENTS)
    mask = agents.get("active").squeeze(-1)
    flat = agents.select(
        "observation",
        "active",
        "action",
        "action_log_prob",
        "advantage",
        "value_target",
        "state_value",
    )[mask]
    adv = flat.get("advantage")
    flat.set("advantage", (adv - adv.mean()) / (adv.std() + 1e-8))
    samples = TensorDict({AGENTS: flat}, batch_size=flat.batch_size)
    m = samples.batch_size[0]
    reward = data.get(("next", *REWARD_KEY)).squeeze(-1)[mask]
    stats = {"aircraft_steps": m, "reward_per_aircraft_step": float(reward.mean()) if m else 0.0}
    sums = {"loss_objective": 0.0, "loss_critic": 0.0, "loss_entropy": 0.0, "entropy": 0.0}
    steps = 0
    params = list(loss.parameters())
    for _ in range(config.epochs):
        order = torch.randperm(m)
        for i in range(0, m, config.minibatch_size):
            batch = samples[order[i : i + config.minibatch_size]]
            values = loss(batch)
            total = values["loss_objective"] + values["loss_critic"] + values["loss_entropy"]
            optimiser.zero_grad()
            total.backward()
            torch.nn.utils.clip_grad_norm_(params, config.max_grad_norm)
            optimiser.step()
            for key in sums:
                if key in values.keys():
                    sums[key] += float(values[key].detach())
            steps += 1
    stats.update({k: v / max(steps, 1) for k, v in sums.items()})
    return stats


def plot_training_curve(metrics_csv: str | Path, out_png: str | Path) -> Path:
    """Plot a ``metrics.csv`` written by :func:`train`: evaluation NMAC/episode (with SE),
    completion and delay against training frames, and the mean reward."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(Path(metrics_csv).open()))
    frames = [int(r["frames"]) for r in rows]
    wall_min = [float(r["wall_time_s"]) / 60 for r in rows]
    reward = [float(r["reward_per_aircraft_step"]) for r in rows]
    ev = [
        (
            int(r["frames"]),
            float(r["wall_time_s"]) / 60,
            float(r["eval_nmac_per_episode"]),
            float(r["eval_nmac_se"] or "nan"),
            float(r["eval_completed_fraction"]),
            float(r["eval_delay_fraction"]),
        )
        for r in rows
        if r["eval_nmac_per_episode"] != ""
    ]
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    if ev:
        x = [e[1] for e in ev]
        # Log axis; an evaluation with no NMAC at all is drawn at the axis floor.
        floor = 0.01
        nmac = [max(e[2], floor) for e in ev]
        se = [0.0 if math.isnan(e[3]) else e[3] for e in ev]
        low = [min(s, n - floor) for s, n in zip(se, nmac, strict=True)]
        axes[0].errorbar(x, nmac, yerr=[low, se], marker="o", ms=3, capsize=2)
        axes[0].axhline(0.05, color="r", ls="--", lw=1, label="target 0.05")
        axes[0].set_yscale("log")
        axes[0].set_ylim(bottom=floor)
        axes[0].legend()
        axes[1].plot(x, [100 * e[5] for e in ev], label="mean delay (% of nominal)")
        axes[1].plot(x, [100 * (1 - e[4]) for e in ev], label="flights not completed (%)")
        axes[1].axhline(10, color="r", ls="--", lw=1)
        axes[1].legend()
    axes[0].set(
        xlabel="training wall time (min)",
        ylabel="NMAC / episode (default scenario)",
        title="periodic evaluation (deterministic)",
    )
    axes[1].set(xlabel="training wall time (min)", ylabel="%", title="throughput")
    axes[2].plot(wall_min, reward, lw=0.8)
    axes[2].set(
        xlabel="training wall time (min)",
        ylabel="reward per aircraft-step",
        title=f"training reward ({frames[-1] if frames else 0} frames)",
    )
    fig.tight_layout()
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png
