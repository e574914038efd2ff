"""PPO training of the shared attention policy with TorchRL.

One iteration: a :class:`torchrl.collectors.Collector` steps ``num_envs`` batched
airspaces for ``rollout_steps`` steps with the stochastic actor; GAE (per-aircraft
``done``/``terminated``, so an aircraft's trajectory ends at its arrival without resetting
the row) gives advantages over ``(B, T, N)``; the active aircraft-steps are then flattened
into one batch (inactive slots never enter the loss) and :class:`ClipPPOLoss` is optimised
for a few epochs of minibatches.

Under degradation (``degradation_r``) the env carries one
:class:`~uas_sep_env.filters.GNSSDegradationTransform` whose ``R`` is a ``(num_envs,)``
tensor; before every rollout the trainer writes the schedule's value into it in place
(:mod:`uas_sep_env.training.schedule`).

With ``cost_limit`` the run is PPO-Lagrangian (:mod:`uas_sep_env.training.lagrangian`): a
cost critic beside the value critic, the cost advantage by GAE over the per-aircraft cost,
the penalised advantage ``(A_r - lambda A_c) / (1 + lambda)`` in the clipped objective, and
the multiplier stepped once per iteration from the mean cost of the episodes that ended in
the rollout; ``metrics.csv`` gains ``train_episode_cost``, ``lagrange_multiplier`` and
``loss_cost_critic``, ``trainer_state.pt`` the cost critic.

Every ``eval_every`` iterations the deterministic policy is screened, and at the end the
best screened checkpoints are confirmed on validation episodes
(:mod:`uas_sep_env.training.selection` states the rule); the winner is ``best.pt``.

Outputs in ``out_dir`` (:mod:`uas_sep_env.training.run_files`): ``metrics.csv`` (one row
an iteration, with the R of its rollout and the screen results), ``best.pt``, ``last.pt``
(with what a resumed run needs), ``trainer_state.pt`` (optimiser state),
``candidates/``, ``selection.csv`` (the confirmation), ``run.json`` (config, seed, steps,
wall time, selection, final evaluation), ``final_evaluation.csv`` and
``training_curve.png``. An out-dir that already holds a run is refused unless
``overwrite`` or ``resume`` is given.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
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
from uas_sep_env.baselines.ppo import (
    PPOPolicy,
    layout_signature,
    load_checkpoint,
    make_networks,
    save_checkpoint,
)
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
from uas_sep_env.training.config import TrainConfig
from uas_sep_env.training.lagrangian import (
    COST_ADVANTAGE,
    COST_TARGET,
    COST_VALUE,
    LagrangeMultiplier,
    cost_estimator,
    penalized_advantage,
)
from uas_sep_env.training.run_files import (
    CANDIDATES_DIR,
    atomic_torch_save,
    atomic_write,
    atomic_write_bytes,
    atomic_write_text,
    prepare_out_dir,
)
from uas_sep_env.training.selection import (
    NOMINAL,
    Candidate,
    CandidatePool,
    condition_name,
    evaluate_conditions,
    selection_score,
)
from uas_sep_env.training.shaping import MixedScenarios

__all__ = ["TrainConfig", "TrainResult", "train", "plot_training_curve"]

logger = logging.getLogger(__name__)

LOGITS = (AGENTS, "logits")
LOG_PROB = (AGENTS, "action_log_prob")
VALUE = (AGENTS, "state_value")
ADVANTAGE = (AGENTS, "advantage")
TARGET = (AGENTS, "value_target")

RESUMABLE_FIELDS = frozenset(
    {"iterations", "max_wall_time_s", "progress", "num_threads", "final_eval_episodes", "out_dir"}
)
"""Config fields a resumed run may change; every other field must equal the saved run's."""

_BASE_COLUMNS = [
    "iteration",
    "frames",
    "aircraft_steps",
    "wall_time_s",
    "degradation_r",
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
_LAGRANGIAN_COLUMNS = ["train_episode_cost", "lagrange_multiplier", "loss_cost_critic"]
_CONDITION_METRICS = (
    ("nmac_per_episode", "nmac_count", 0),
    ("nmac_se", "nmac_count", 1),
    ("completed_fraction", "completed_fraction", 0),
    ("delay_fraction", "mean_delay_fraction", 0),
)


def metrics_columns(config: TrainConfig) -> list[str]:
    """The ``metrics.csv`` header of a run: the base columns (``eval_*`` is the nominal
    screen), then ``eval_R<r>_*`` for each degraded screen condition and ``screen_score``."""
    extra = [
        f"eval_{condition_name(r)}_{column}"
        for r in config.selection_conditions()
        for column, _, _ in _CONDITION_METRICS
    ]
    lagrangian = _LAGRANGIAN_COLUMNS if config.cost_limit is not None else []
    return [*_BASE_COLUMNS, *lagrangian, *extra, "screen_score"]


def _screen_row(results: dict[str, dict[str, tuple[float, float]]], score: float) -> dict[str, Any]:
    nominal = results[NOMINAL]
    row: dict[str, Any] = {
        "eval_nmac_per_episode": nominal["nmac_count"][0],
        "eval_nmac_se": nominal["nmac_count"][1],
        "eval_completed_fraction": nominal["completed_fraction"][0],
        "eval_delay_fraction": nominal["mean_delay_fraction"][0],
        "eval_speed_changes": nominal["speed_changes"][0],
        "screen_score": score,
    }
    for name, summary in results.items():
        if name == NOMINAL:
            continue
        for column, metric, index in _CONDITION_METRICS:
            row[f"eval_{name}_{column}"] = summary[metric][index]
    return row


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
    selection: dict[str, Any] | None = None


def training_reward(config: TrainConfig) -> SeparationReward:
    """The reward the policy is trained on: the default :class:`SeparationReward` plus the
    config's NMAC-entry and off-cruise terms."""
    return SeparationReward(
        nmac_entry_penalty=config.nmac_entry_penalty,
        slow_flight_weight=config.slow_flight_weight,
        fast_flight_weight=config.fast_flight_weight,
    )


def _make_env(
    config: TrainConfig, scenario: Any, seed: int | None = None
) -> tuple[TransformedEnv, torch.Tensor | None]:
    """The training env and, under degradation, the ``(num_envs,)`` float tensor ``R`` its
    :class:`GNSSDegradationTransform` reads at every step (``None`` for nominal training).

    The caller changes the intensity in place (``R.fill_(value)``;
    :meth:`DegradationSchedule.fill`). The observation spec is built once with ``R`` at the
    schedule's maximum, so its widened bounds hold for the whole run; ``R`` is then set to
    the first iteration's values.

    Args:
        seed: Seed of the env and of the transform's generator (default ``config.seed``).
    """
    seed = config.seed if seed is None else seed
    base = UASSepTorchEnv(
        num_envs=config.num_envs,
        scenario=scenario,
        seed=seed,
        validate_actions=False,
        reward_fn=training_reward(config),
    )
    schedule = config.schedule()
    if schedule is None:
        return TransformedEnv(base, Compose()), None
    try:
        from uas_sep_env.stages.transforms import GNSSDegradationTransform
    except ImportError as exc:
        raise ImportError(
            "training under degradation needs uas_sep_env.filters."
            "GNSSDegradationTransform, which this installation lacks"
        ) from exc
    R = torch.full((config.num_envs,), schedule.maximum(), dtype=torch.float32)
    from uas_sep_env.training.config import LEGACY_THREATS

    model = LEGACY_THREATS.get(config.degradation_model, config.degradation_model)
    transform = GNSSDegradationTransform(R, model=model, seed=seed)
    env = TransformedEnv(base, Compose(transform))
    env.observation_spec  # noqa: B018 -- build (and cache) the spec at the schedule's maximum
    schedule.fill(R, 1)
    return env, R


def train(
    config: TrainConfig | None = None,
    scenario: Scenario | Any | None = None,
    eval_scenario: Scenario | None = None,
    *,
    overwrite: bool = False,
    resume: bool = False,
) -> TrainResult:
    """Train the attention policy with PPO; see the module docstring for the outputs.

    Args:
        config: :class:`TrainConfig` (default values if ``None``).
        scenario: Training scenario or source (default: :class:`MixedScenarios` of the
            default scenario and :class:`RandomScenarios`, per ``fixed_scenario_fraction``).
        eval_scenario: Scenario of the screens, the confirmation and the final evaluation
            (default scenario).
        overwrite: ``config.out_dir`` may hold a previous run: delete its outputs and start fresh.
        resume: Continue the run in ``config.out_dir`` from its ``last.pt`` (weights,
            optimiser state, counters, candidates and best score): ``metrics.csv`` keeps
            the rows up to that checkpoint and is appended to. Only
            :data:`RESUMABLE_FIELDS` of the config may differ from the saved run's. The
            environments restart (fresh episodes, seeded from ``seed`` and the iteration),
            so a resumed run is deterministic but differs from an uninterrupted one.

    Raises:
        OutDirNotEmptyError: the out-dir holds a run and neither ``overwrite`` nor ``resume``.
    """
    config = config if config is not None else TrainConfig()
    if not isinstance(config, TrainConfig):
        raise TypeError(f"config must be a TrainConfig, got {type(config).__name__}")
    resuming = prepare_out_dir(Path(config.out_dir), overwrite=overwrite, resume=resume)
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(config.num_threads)
    try:
        with torch.random.fork_rng():
            torch.manual_seed(config.seed)
            return _train(config, scenario, eval_scenario, resuming)
    finally:
        torch.set_num_threads(previous_threads)


@dataclass
class _Progress:
    """Counters a resumed run restores from ``last.pt``."""

    iteration: int = 0
    frames: int = 0
    elapsed_s: float = 0.0
    best_score: float = math.inf
    candidates: tuple[Candidate, ...] = ()
    lagrange_multiplier: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "lagrange_multiplier": self.lagrange_multiplier,
            "iteration": self.iteration,
            "frames": self.frames,
            "elapsed_s": self.elapsed_s,
            "best_score": self.best_score if math.isfinite(self.best_score) else None,
            "candidates": [c.to_dict() for c in self.candidates],
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> _Progress:
        best = data.get("best_score")
        return cls(
            iteration=int(data["iteration"]),
            frames=int(data["frames"]),
            elapsed_s=float(data["elapsed_s"]),
            best_score=math.inf if best is None else float(best),
            candidates=tuple(Candidate.from_dict(c) for c in data.get("candidates", ())),
            lagrange_multiplier=data.get("lagrange_multiplier"),
        )


def _resume_seed(seed: int, iteration: int) -> int:
    """Seed of the envs and sampling of a run resumed after ``iteration`` (``seed`` at 0)."""
    return seed if iteration == 0 else (seed * 1_000_003 + iteration) % (2**31 - 1)


def _load_resume(
    config: TrainConfig, out: Path
) -> tuple[AttentionNetwork, AttentionNetwork, _Progress, dict[str, Any] | None]:
    """Weights, counters and trainer state (optimiser, cost critic) of the run in ``out``
    (see :func:`train`)."""
    actor, critic, meta = load_checkpoint(out / "last.pt")
    if critic is None or "resume" not in meta or "config" not in meta:
        raise ValueError(f"{out / 'last.pt'} was not written by this trainer's resumable format")
    saved, current = dict(meta["config"]), _json_safe(asdict(config))
    differing = sorted(
        k for k in set(saved) | set(current)
        if k not in RESUMABLE_FIELDS and saved.get(k) != current.get(k)
    )
    if differing:
        detail = ", ".join(f"{k}: {saved.get(k)!r} -> {current.get(k)!r}" for k in differing)
        raise ValueError(
            f"cannot resume {out}: the config differs from the saved run's in {detail}; only "
            f"{sorted(RESUMABLE_FIELDS)} may change"
        )
    progress = _Progress.from_dict(meta["resume"])
    trainer_state = None
    state_path = out / "trainer_state.pt"
    if state_path.is_file():
        state = torch.load(state_path, map_location="cpu", weights_only=True)
        if int(state.get("iteration", -1)) == progress.iteration:
            trainer_state = state
    if trainer_state is None:
        logger.warning("no optimiser state for iteration %d in %s; Adam restarts", progress.iteration, out)
    return actor.train(), critic.train(), progress, trainer_state


def _open_metrics(path: Path, columns: list[str], resume_iteration: int | None) -> Any:
    """``metrics.csv`` opened for appending rows: fresh (header only) or, when resuming,
    with the rows up to ``resume_iteration`` kept (rewritten atomically)."""
    if resume_iteration is None:
        atomic_write_text(path, ",".join(columns) + "\r\n")
    else:
        with path.open(newline="") as fh:
            reader = csv.DictReader(fh)
            if reader.fieldnames != columns:
                raise ValueError(
                    f"cannot resume: {path} has columns {reader.fieldnames}, this run writes {columns}"
                )
            kept = [r for r in reader if int(r["iteration"]) <= resume_iteration]
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=columns)
        writer.writeheader()
        writer.writerows(kept)
        atomic_write_text(path, buffer.getvalue())
    return path.open("a", newline="")


def _train(
    config: TrainConfig, scenario: Any, eval_scenario: Scenario | None, resuming: bool
) -> TrainResult:
    out = Path(config.out_dir)
    if scenario is None:
        scenario = MixedScenarios(RandomScenarios(), fixed_fraction=config.fixed_scenario_fraction)
    progress, trainer_state = _Progress(), None
    if resuming:
        actor_net, critic_net, progress, trainer_state = _load_resume(config, out)
        torch.manual_seed(_resume_seed(config.seed, progress.iteration))
    env, R = _make_env(config, scenario, seed=_resume_seed(config.seed, progress.iteration))
    layout = env.base_env.layout
    if not resuming:
        actor_net, critic_net = _initial_networks(config, layout)
    elif layout_signature(actor_net.layout) != layout_signature(layout):
        raise ValueError(
            f"cannot resume {out}: last.pt was trained on layout {layout_signature(actor_net.layout)}, "
            f"the env's is {layout_signature(layout)}"
        )
    schedule = config.schedule()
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
    lagrangian = _make_lagrangian(config, layout, progress, trainer_state)
    trained = list(loss.parameters()) + (list(lagrangian.critic.parameters()) if lagrangian else [])
    optimiser = torch.optim.Adam(trained, lr=config.learning_rate)
    if trainer_state is not None:
        optimiser.load_state_dict(trainer_state["optimiser"])
    frames_per_batch = config.num_envs * config.rollout_steps

    columns = metrics_columns(config)
    metrics_path = out / "metrics.csv"
    best_path, last_path = out / "best.pt", out / "last.pt"
    pool = CandidatePool(out / CANDIDATES_DIR, config.confirm_candidates, progress.candidates)
    r_values = config.selection_conditions()
    config_dict = _json_safe(asdict(config))
    frames, iteration, best_score = progress.frames, progress.iteration, progress.best_score
    start = time.monotonic() - progress.elapsed_s

    def elapsed() -> float:
        return time.monotonic() - start

    def out_of_time() -> bool:
        return config.max_wall_time_s is not None and elapsed() >= config.max_wall_time_s

    def save(path: Path, extra: dict[str, Any]) -> None:
        if lagrangian is not None:
            extra = {**extra, "lagrangian": {"cost_limit": config.cost_limit,
                                             "multiplier": lagrangian.multiplier.value}}
        atomic_write(path, lambda tmp: save_checkpoint(tmp, actor_net, critic_net, extra=extra))

    finished = iteration >= config.iterations or out_of_time()
    bar = tqdm(total=config.iterations, initial=iteration, desc="train", unit="it",
               disable=not config.progress)
    fh = _open_metrics(metrics_path, columns, progress.iteration if resuming else None)
    collector = None
    try:
        writer = csv.DictWriter(fh, fieldnames=columns)
        if not finished:
            if R is not None and schedule is not None:
                schedule.fill(R, iteration + 1)
            collector = Collector(
                env,
                actor,
                frames_per_batch=frames_per_batch,
                total_frames=-1,
                auto_register_policy_transforms=False,
            )
            for data in collector:
                iteration += 1
                frames += frames_per_batch
                row: dict[str, Any] = {c: "" for c in columns}
                row.update(_update(config, loss, optimiser, data, lagrangian))
                row.update(iteration=iteration, frames=frames)
                if R is not None:
                    row["degradation_r"] = float(R[0])  # the degraded rows' R
                ended = data.get(("next", "done")).squeeze(-1)
                if bool(ended.any()):
                    row["train_episodes"] = int(ended.sum())
                    row["train_nmac_per_episode"] = float(
                        data.get(("next", INFO, "nmac_count"))[ended].float().mean()
                    )
                last = iteration >= config.iterations or out_of_time()
                screened = iteration % config.eval_every == 0 or last
                if screened:
                    policy = PPOPolicy(actor_net, critic_net, deterministic=True)
                    results = evaluate_conditions(
                        policy, r_values, config.eval_episodes, config.eval_seed, eval_scenario
                    )
                    actor_net.train()
                    critic_net.train()
                    score = selection_score(results, config.selection_degraded_weight)
                    row.update(_screen_row(results, score))
                    logger.info(
                        "iteration %d (R %s): screen %s, score %.3f",
                        iteration,
                        row["degradation_r"] if R is not None else "nominal",
                        ", ".join(f"{k} NMAC {v['nmac_count'][0]:.2f}" for k, v in results.items()),
                        score,
                    )
                row["wall_time_s"] = elapsed()
                # The row goes to disk before the checkpoint that a resume would restart from.
                writer.writerow(row)
                fh.flush()
                if screened:
                    extra = {
                        "config": config_dict,
                        "iteration": iteration,
                        "frames": frames,
                        "wall_time_s": elapsed(),
                        "degradation_r": row["degradation_r"] if R is not None else None,
                        "eval": {k: list(v) for k, v in results[NOMINAL].items()},
                        "screen": {name: {k: list(v) for k, v in s.items()} for name, s in results.items()},
                        "screen_score": score,
                    }
                    pool.offer(iteration, score, lambda path, e=extra: save(path, e))
                    if score <= best_score:
                        best_score = score
                        save(best_path, extra)
                    state = _Progress(iteration, frames, elapsed(), best_score, tuple(pool.candidates),
                                      lagrangian.multiplier.value if lagrangian else None)
                    trainer_payload: dict[str, Any] = {"iteration": iteration, "optimiser": optimiser.state_dict()}
                    if lagrangian is not None:
                        trainer_payload["cost_critic"] = lagrangian.critic_net.state_dict()
                    atomic_torch_save(out / "trainer_state.pt", trainer_payload)
                    save(last_path, {**extra, "resume": state.to_dict()})
                bar.update(1)
                bar.set_postfix(
                    r=f"{row['reward_per_aircraft_step']:.4f}",
                    nmac=row["train_nmac_per_episode"] or "-",
                )
                if last:
                    break
                if R is not None and schedule is not None:
                    schedule.fill(R, iteration + 1)  # in place: the transform reads R
    finally:
        fh.close()
        bar.close()
        if collector is not None:
            collector.shutdown()
    wall = elapsed()
    selection = None
    if config.confirm_candidates > 0:
        selection = _confirm(config, pool, out, eval_scenario)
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
            "note": "nominal, benchmark seeds; reported only, never used for selection",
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
        "resumed_from_iteration": progress.iteration if resuming else None,
        "screen": {
            "every_iterations": config.eval_every,
            "episodes": config.eval_episodes,
            "seed": config.eval_seed,
            "conditions": [NOMINAL, *(condition_name(r) for r in r_values)],
            "degraded_weight": config.selection_degraded_weight,
        },
        "best_score": best_score,
        "lagrangian": None if lagrangian is None else {
            "cost_limit": config.cost_limit,
            "final_multiplier": lagrangian.multiplier.value,
            "multiplier_lr": config.lagrangian_lr,
            "measured_on": "mean team cost of the training episodes that ended in each rollout",
        },
        "selection": selection,
        "final_evaluation": final,
    }
    atomic_write_text(out / "run.json", json.dumps(_json_safe(run), indent=2))
    try:
        plot_training_curve(metrics_path, out / "training_curve.png")
    except ImportError:
        logger.warning("matplotlib is not installed; skipping the training-curve plot")
    return TrainResult(out, best_path, last_path, iteration, frames, wall, final, selection)


def _confirm(
    config: TrainConfig, pool: CandidatePool, out: Path, eval_scenario: Scenario | None
) -> dict[str, Any]:
    """Re-evaluate the pool's candidates and ``last.pt`` on the validation episodes; copy the
    best confirmed one to ``best.pt``; write ``selection.csv``. Returns the record for
    ``run.json``."""
    r_values = config.selection_conditions()
    entries: list[tuple[int, Path, float | None]] = [
        (c.iteration, pool.path_for(c.iteration), c.screen_score) for c in pool.candidates
    ]
    last = out / "last.pt"
    last_meta = load_checkpoint(last)[2]
    if int(last_meta["iteration"]) not in {e[0] for e in entries}:
        entries.append((int(last_meta["iteration"]), last, last_meta.get("screen_score")))
    rows: list[dict[str, Any]] = []
    best: tuple[float, int, Path] | None = None
    for iteration, path, screen_score in entries:
        policy = PPOPolicy.load(path)
        results = evaluate_conditions(
            policy, r_values, config.confirm_episodes, config.confirm_seed, eval_scenario
        )
        score = selection_score(results, config.selection_degraded_weight)
        logger.info(
            "confirmation of iteration %d: %s, score %.3f",
            iteration,
            ", ".join(f"{k} NMAC {v['nmac_count'][0]:.2f}" for k, v in results.items()),
            score,
        )
        rows.append(
            {
                "iteration": iteration,
                "checkpoint": path.name if path == last else f"{CANDIDATES_DIR}/{path.name}",
                "screen_score": screen_score,
                "confirmed_score": score,
                "results": {name: {k: list(v) for k, v in s.items()} for name, s in results.items()},
            }
        )
        if best is None or (score, -iteration) < (best[0], -best[1]):
            best = (score, iteration, path)
    assert best is not None
    atomic_write_bytes(out / "best.pt", best[2].read_bytes())
    _write_selection_csv(out / "selection.csv", rows, [NOMINAL, *(condition_name(r) for r in r_values)])
    return {
        "rule": "lowest confirmed selection_score (uas_sep_env.training.selection); "
        "candidates are the best screens and the last checkpoint",
        "episodes": config.confirm_episodes,
        "seed": config.confirm_seed,
        "conditions": [NOMINAL, *(condition_name(r) for r in r_values)],
        "adversary": "GNSSDegradationTransform(R, model='deterministic')",
        "degraded_weight": config.selection_degraded_weight,
        "chosen_iteration": best[1],
        "chosen_score": best[0],
        "candidates": rows,
    }


def _write_selection_csv(path: Path, rows: list[dict[str, Any]], conditions: list[str]) -> None:
    columns = ["iteration", "checkpoint", "screen_score", "confirmed_score"]
    for name in conditions:
        columns += [f"{name}_{c}" for c, _, _ in _CONDITION_METRICS]
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns)
    writer.writeheader()
    for row in rows:
        flat = {k: row[k] for k in columns[:4]}
        for name in conditions:
            for column, metric, index in _CONDITION_METRICS:
                flat[f"{name}_{column}"] = row["results"][name][metric][index]
        writer.writerow(flat)
    atomic_write_text(path, buffer.getvalue())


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


@dataclass
class _Lagrangian:
    """PPO-Lagrangian state of a run: the multiplier, the cost critic and its GAE."""

    multiplier: LagrangeMultiplier
    critic_net: AttentionNetwork
    critic: TensorDictModule
    estimator: Any


def _make_lagrangian(
    config: TrainConfig, layout: ObservationLayout, progress: _Progress, trainer_state: dict[str, Any] | None
) -> _Lagrangian | None:
    """The multiplier and a fresh (or resumed) cost critic when ``config.cost_limit`` is set."""
    if config.cost_limit is None:
        return None
    _, critic_net = make_networks(layout, config.embed_dim, config.num_heads)
    if trainer_state is not None and "cost_critic" in trainer_state:
        critic_net.load_state_dict(trainer_state["cost_critic"])
    critic_net.train()
    multiplier = LagrangeMultiplier(config.cost_limit, config.lagrangian_multiplier_init,
                                    config.lagrangian_lr, config.lagrangian_upper_bound)
    if progress.lagrange_multiplier is not None:
        multiplier.load_state_dict({"value": progress.lagrange_multiplier})
    critic = TensorDictModule(ActiveRows(critic_net), in_keys=[OBSERVATION_KEY, ACTIVE_KEY], out_keys=[COST_VALUE])
    return _Lagrangian(multiplier, critic_net, critic, cost_estimator(critic, config.gamma, config.gae_lambda))


def _update(
    config: TrainConfig, loss: ClipPPOLoss, optimiser: torch.optim.Optimizer, data: TensorDict,
    lagrangian: _Lagrangian | None = None,
) -> dict[str, float]:
    """GAE over ``(B, T, N)``, then PPO epochs over the flattened active aircraft-steps.

    With ``lagrangian``: first the multiplier step from the mean cost of the episodes that
    ended in ``data`` (kept when none did), then the cost GAE, and the PPO objective uses the
    penalised advantage; the cost critic is fitted beside the value critic."""
    stats: dict[str, float] = {}
    with torch.no_grad():
        loss.value_estimator(
            data, params=loss.critic_network_params, target_params=loss.target_critic_network_params
        )
        if lagrangian is not None:
            ended = data.get(("next", "done")).squeeze(-1)
            episode_cost = (float(data.get(("next", INFO, "episode_cost"))[ended].float().mean())
                            if bool(ended.any()) else None)
            stats["train_episode_cost"] = math.nan if episode_cost is None else episode_cost
            stats["lagrange_multiplier"] = lagrangian.multiplier.update(episode_cost)
            lagrangian.estimator(data)
    agents = data.get(AGENTS)
    mask = agents.get("active").squeeze(-1)
    keys = ["observation", "active", "action", "action_log_prob", "advantage", "value_target", "state_value"]
    if lagrangian is not None:
        keys += [COST_ADVANTAGE[1], COST_TARGET[1]]
    flat = agents.select(*keys)[mask]
    adv = flat.get("advantage")
    if lagrangian is None:
        flat.set("advantage", (adv - adv.mean()) / (adv.std() + 1e-8))
    else:
        flat.set("advantage", penalized_advantage(adv, flat.get(COST_ADVANTAGE[1]), lagrangian.multiplier.value))
    samples = TensorDict({AGENTS: flat}, batch_size=flat.batch_size)
    m = samples.batch_size[0]
    reward = data.get(("next", *REWARD_KEY)).squeeze(-1)[mask]
    stats.update({"aircraft_steps": m, "reward_per_aircraft_step": float(reward.mean()) if m else 0.0})
    sums = {"loss_objective": 0.0, "loss_critic": 0.0, "loss_entropy": 0.0, "entropy": 0.0}
    if lagrangian is not None:
        sums["loss_cost_critic"] = 0.0
    steps = 0
    params = list(loss.parameters()) + (list(lagrangian.critic.parameters()) if lagrangian else [])
    for _ in range(config.epochs):
        order = torch.randperm(m)
        for i in range(0, m, config.minibatch_size):
            batch = samples[order[i : i + config.minibatch_size]]
            values = loss(batch)
            total = values["loss_objective"] + values["loss_critic"] + values["loss_entropy"]
            if lagrangian is not None:
                predicted = lagrangian.critic(batch.select(OBSERVATION_KEY, ACTIVE_KEY)).get(COST_VALUE)
                cost_loss = config.critic_coef * torch.nn.functional.smooth_l1_loss(
                    predicted, batch.get((AGENTS, COST_TARGET[1])))
                total = total + cost_loss
                values = values.set("loss_cost_critic", cost_loss.detach())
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


def _read_stages(metrics_csv: str | Path | Sequence[str | Path]) -> list[list[dict[str, str]]]:
    paths = [metrics_csv] if isinstance(metrics_csv, str | Path) else list(metrics_csv)
    if not paths:
        raise ValueError("plot_training_curve needs at least one metrics.csv")
    stages = []
    for path in paths:
        with Path(path).open(newline="") as fh:
            stages.append(list(csv.DictReader(fh)))
    return stages


def _value(row: dict[str, str], key: str) -> float:
    text = row.get(key, "")
    return float(text) if text not in ("", None) else math.nan


def plot_training_curve(
    metrics_csv: str | Path | Sequence[str | Path], out_png: str | Path
) -> Path:
    """Plot one ``metrics.csv`` written by :func:`train`, or several (the stages of one
    lineage, drawn end to end with a dotted line at each stage boundary): screen NMAC/episode
    (with SE) nominal and under each degraded screen condition, completion and delay, the
    mean training reward and the degradation ``R`` of the rollouts, against wall time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stages = _read_stages(metrics_csv)
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    offset, boundaries, total_frames = 0.0, [], 0
    series: dict[str, list[tuple[float, float, float]]] = {}
    delay, undone, reward, degradation = [], [], [], []
    for rows in stages:
        for r in rows:
            t = offset + float(r["wall_time_s"]) / 60
            reward.append((t, float(r["reward_per_aircraft_step"])))
            degradation.append((t, _value(r, "degradation_r")))
            if r.get("eval_nmac_per_episode", "") == "":
                continue
            series.setdefault("nominal", []).append(
                (t, _value(r, "eval_nmac_per_episode"), _value(r, "eval_nmac_se"))
            )
            delay.append((t, 100 * _value(r, "eval_delay_fraction")))
            undone.append((t, 100 * (1 - _value(r, "eval_completed_fraction"))))
            for key in r:
                if key.startswith("eval_R") and key.endswith("_nmac_per_episode") and r[key] != "":
                    name = key[len("eval_") : -len("_nmac_per_episode")]
                    se = _value(r, f"eval_{name}_nmac_se")
                    series.setdefault(name, []).append((t, float(r[key]), se))
        if rows:
            offset += float(rows[-1]["wall_time_s"]) / 60
            total_frames += int(rows[-1]["frames"])
        boundaries.append(offset)
    floor = 0.01  # log axis: a screen with no NMAC at all is drawn at the floor
    for name, points in series.items():
        x = [p[0] for p in points]
        y = [max(p[1], floor) for p in points]
        se = [0.0 if math.isnan(p[2]) else p[2] for p in points]
        low = [min(s, v - floor) for s, v in zip(se, y, strict=True)]
        label = "nominal" if name == "nominal" else f"adversary {name.replace('R', 'R = ')}"
        axes[0].errorbar(x, y, yerr=[low, se], marker="o", ms=2.5, capsize=1.5, lw=0.8, label=label)
    if series:
        axes[0].axhline(0.05, color="r", ls="--", lw=1, label="nominal target 0.05")
        if "R1" in series:
            axes[0].axhline(10.7, color="tab:orange", ls="--", lw=1, label="R = 1 target 10.7")
        axes[0].set_yscale("log")
        axes[0].set_ylim(bottom=floor)
        axes[0].legend(fontsize=8)
    if delay:
        axes[1].plot([d[0] for d in delay], [d[1] for d in delay], label="mean delay (% of nominal)")
        axes[1].plot([u[0] for u in undone], [u[1] for u in undone], label="flights not completed (%)")
        axes[1].axhline(10, color="r", ls="--", lw=1)
        axes[1].legend(fontsize=8)
    axes[2].plot([p[0] for p in reward], [p[1] for p in reward], lw=0.6)
    if any(not math.isnan(d[1]) for d in degradation):
        twin = axes[2].twinx()
        twin.plot([d[0] for d in degradation], [d[1] for d in degradation], color="tab:red", lw=1)
        twin.set_ylabel("training R (degraded rows)", color="tab:red")
        twin.set_ylim(-0.02, 1.02)
    for ax in axes:
        for b in boundaries[:-1]:
            ax.axvline(b, color="k", ls=":", lw=0.8)
    axes[0].set(
        xlabel="training wall time (min)",
        ylabel="NMAC / episode (default scenario)",
        title="periodic screen (deterministic policy)",
    )
    axes[1].set(xlabel="training wall time (min)", ylabel="%", title="throughput (nominal)")
    axes[2].set(
        xlabel="training wall time (min)",
        ylabel="reward per aircraft-step",
        title=f"training reward ({total_frames} frames)",
    )
    fig.tight_layout()
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png
