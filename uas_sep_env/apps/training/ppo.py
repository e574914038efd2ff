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
(:mod:`uas_sep_env.apps.training.schedule`).

With ``cost_limit`` the run is PPO-Lagrangian (:mod:`uas_sep_env.apps.training.lagrangian`): a
cost critic beside the value critic, the cost advantage by GAE over the per-aircraft cost,
the penalised advantage ``(A_r - lambda A_c) / (1 + lambda)`` in the clipped objective, and
the multiplier stepped once per iteration from the mean cost of the episodes that ended in
the rollout; ``metrics.csv`` gains ``train_episode_cost``, ``lagrange_multiplier`` and
``loss_cost_critic``, ``trainer_state.pt`` the cost critic.

Every ``eval_every`` iterations the deterministic policy is screened, and at the end the
best screened checkpoints are confirmed on validation episodes
(:mod:`uas_sep_env.apps.training.selection` states the rule); the winner is ``best.pt``.

Outputs in ``out_dir`` (:mod:`uas_sep_env.apps.training.run_files`): ``metrics.csv`` (one row
an iteration, with the R of its rollout and the screen results), ``best.pt``, ``last.pt``
(with what a resumed run needs), ``trainer_state.pt`` (optimiser state),
``candidates/``, ``selection.csv`` (the confirmation), ``run.json`` (config, seed, steps,
wall time, selection, final evaluation), ``final_evaluation.csv`` and
``training_curve.png``. An out-dir that already holds a run is refused unless
``overwrite`` or ``resume`` is given.
"""

from __future__ import annotations

import copy
import csv
import io
import json
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs import Compose, TransformedEnv
from tqdm.auto import tqdm

from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv
from uas_sep_env.apps.evaluation import evaluate
from uas_sep_env.apps.training.averaging import SNAPSHOTS_DIR, averaged_candidates, keep_snapshot
from uas_sep_env.apps.training.config import TrainConfig
from uas_sep_env.apps.training.curve import plot_training_curve
from uas_sep_env.apps.training.learner import Models, make_models, set_clip_epsilon, set_learning_rate, update
from uas_sep_env.apps.training.resume import (
    _load_resume,
    _open_metrics,
    _Progress,
    _resume_seed,
)
from uas_sep_env.apps.training.run_files import (
    CANDIDATES_DIR,
    atomic_torch_save,
    atomic_write,
    atomic_write_bytes,
    atomic_write_text,
    prepare_out_dir,
)
from uas_sep_env.apps.training.selection import (
    NOMINAL,
    CandidatePool,
    condition_name,
    evaluate_conditions,
    selection_score,
)
from uas_sep_env.apps.training.shaping import MixedScenarios
from uas_sep_env.baselines.network import AttentionNetwork
from uas_sep_env.baselines.ppo import (
    PPOPolicy,
    layout_signature,
    load_checkpoint,
    make_networks,
    save_checkpoint,
)
from uas_sep_env.files import json_safe
from uas_sep_env.keys import INFO
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.reward import SeparationReward
from uas_sep_env.scenario import Scenario
from uas_sep_env.scenario_generator import RandomScenarios

__all__ = ["TrainConfig", "TrainResult", "train", "make_env", "make_collector", "screen", "plot_training_curve"]

logger = logging.getLogger(__name__)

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
    config's NMAC-entry, off-cruise and proximity terms."""
    return SeparationReward(
        conflict_penalty=config.conflict_penalty,
        conflict_radius_m=config.conflict_radius_m,
        nmac_entry_penalty=config.nmac_entry_penalty,
        slow_flight_weight=config.slow_flight_weight,
        fast_flight_weight=config.fast_flight_weight,
    )


def make_env(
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
        device=config.device,
        kernel=config.kernel,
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
    R = torch.full((config.num_envs,), schedule.maximum(), dtype=torch.float32, device=base.device)
    from uas_sep_env.apps.training.config import LEGACY_THREATS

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
class _Run:
    """Everything one training run holds while it iterates (built by :func:`_start_run`)."""

    config: TrainConfig
    out: Path
    eval_scenario: Scenario | None
    env: TransformedEnv
    R: torch.Tensor | None
    models: Models
    pool: CandidatePool
    progress: _Progress
    resuming: bool
    started: float
    columns: list[str] = field(default_factory=list)
    config_dict: dict[str, Any] = field(default_factory=dict)

    @property
    def best_path(self) -> Path:
        return self.out / "best.pt"

    @property
    def last_path(self) -> Path:
        return self.out / "last.pt"

    @property
    def metrics_path(self) -> Path:
        return self.out / "metrics.csv"

    def elapsed(self) -> float:
        return time.monotonic() - self.started

    def out_of_time(self) -> bool:
        limit = self.config.max_wall_time_s
        return limit is not None and self.elapsed() >= limit

    def save(self, path: Path, extra: dict[str, Any]) -> None:
        """Write a checkpoint of the current networks atomically (``extra`` as metadata)."""
        lagrangian = self.models.lagrangian
        if lagrangian is not None:
            extra = {**extra, "lagrangian": {"cost_limit": self.config.cost_limit,
                                             "multiplier": lagrangian.multiplier.value}}
        atomic_write(path, lambda tmp: save_checkpoint(tmp, self.models.actor_net, self.models.critic_net,
                                                       extra=extra))


def _start_run(config: TrainConfig, scenario: Any, eval_scenario: Scenario | None, resuming: bool) -> _Run:
    """make_env + make_models: the env, the networks (fresh, warm-started or resumed), the
    learner and the candidate pool."""
    out = Path(config.out_dir)
    if scenario is None:
        scenario = MixedScenarios(RandomScenarios(), fixed_fraction=config.fixed_scenario_fraction)
    progress, trainer_state = _Progress(), None
    if resuming:
        actor_net, critic_net, progress, trainer_state = _load_resume(config, out)
        torch.manual_seed(_resume_seed(config.seed, progress.iteration))
    env, R = make_env(config, scenario, seed=_resume_seed(config.seed, progress.iteration))
    layout = env.base_env.layout
    if not resuming:
        actor_net, critic_net = _initial_networks(config, layout)
    elif layout_signature(actor_net.layout) != layout_signature(layout):
        raise ValueError(
            f"cannot resume {out}: last.pt was trained on layout {layout_signature(actor_net.layout)}, "
            f"the env's is {layout_signature(layout)}"
        )
    models = make_models(config, actor_net, critic_net, progress.lagrange_multiplier, trainer_state)
    pool = CandidatePool(out / CANDIDATES_DIR, config.confirm_candidates, progress.candidates)
    return _Run(config, out, eval_scenario, env, R, models, pool, progress, resuming,
                time.monotonic() - progress.elapsed_s, metrics_columns(config), json_safe(asdict(config)))


def make_collector(run: _Run) -> Collector:
    """The rollout collector: ``num_envs x rollout_steps`` frames per batch of the
    stochastic actor, collected without gradients (TorchRL's collector runs the policy under
    ``torch.no_grad``)."""
    return Collector(run.env, run.models.actor, frames_per_batch=run.config.num_envs * run.config.rollout_steps,
                     total_frames=-1, auto_register_policy_transforms=False)


def screen(run: _Run) -> tuple[dict[str, dict[str, tuple[float, float]]], float]:
    """The periodic screen: the deterministic policy on ``eval_episodes`` episodes per
    condition, scored by :func:`selection_score`. It flies a CPU copy of the actor on CPU
    envs, so the training networks keep their mode and device and the screen's figures do not
    depend on ``config.device``."""
    config = run.config
    actor = copy.deepcopy(run.models.actor_net).cpu().use_fast_tanh(False)  # screens score the exact network
    results = evaluate_conditions(PPOPolicy(actor, deterministic=True), config.selection_conditions(),
                                  config.eval_episodes, config.eval_seed, run.eval_scenario)
    return results, selection_score(results, config.selection_degraded_weight)


def _iteration_row(run: _Run, data: TensorDict, stats: dict[str, Any], iteration: int,
                   frames: int) -> dict[str, Any]:
    """The ``metrics.csv`` row of an iteration, before its screen and wall time."""
    row: dict[str, Any] = {c: "" for c in run.columns}
    row.update(stats)
    row.update(iteration=iteration, frames=frames)
    if run.R is not None:
        row["degradation_r"] = float(run.R[0])  # the degraded rows' R
    ended = data.get(("next", "done")).squeeze(-1)
    if bool(ended.any()):
        row["train_episodes"] = int(ended.sum())
        row["train_nmac_per_episode"] = float(data.get(("next", INFO, "nmac_count"))[ended].float().mean())
    return row


def _keep_screened(run: _Run, row: dict[str, Any], results: dict[str, Any], score: float) -> None:
    """Offer a screened checkpoint to the pool, update ``best.pt``, and write what a resume
    restarts from (``trainer_state.pt``, then ``last.pt``)."""
    p, models = run.progress, run.models
    extra = {
        "config": run.config_dict,
        "iteration": p.iteration,
        "frames": p.frames,
        "wall_time_s": run.elapsed(),
        "degradation_r": row["degradation_r"] if run.R is not None else None,
        "eval": {k: list(v) for k, v in results[NOMINAL].items()},
        "screen": {name: {k: list(v) for k, v in s.items()} for name, s in results.items()},
        "screen_score": score,
    }
    run.pool.offer(p.iteration, score, lambda path, e=extra: run.save(path, e))
    if run.config.average_last:
        keep_snapshot(run.out / SNAPSHOTS_DIR, p.iteration, lambda path, e=extra: run.save(path, e),
                      max(run.config.average_last))
    if score <= p.best_score:
        p.best_score = score
        run.save(run.best_path, extra)
    multiplier = models.lagrangian.multiplier.value if models.lagrangian else None
    state = _Progress(p.iteration, p.frames, run.elapsed(), p.best_score, tuple(run.pool.candidates), multiplier)
    trainer_payload: dict[str, Any] = {"iteration": p.iteration, "optimiser": models.optimiser.state_dict()}
    if models.lagrangian is not None:
        trainer_payload["cost_critic"] = models.lagrangian.critic_net.state_dict()
    atomic_torch_save(run.out / "trainer_state.pt", trainer_payload)
    run.save(run.last_path, {**extra, "resume": state.to_dict()})


def _iterate(run: _Run, writer: csv.DictWriter, fh: Any, bar: Any) -> None:
    """collect -> update -> (every ``eval_every`` iterations and at the end) screen, until
    ``iterations`` or the wall-time budget is reached."""
    config, p, schedule = run.config, run.progress, run.config.schedule()
    if run.R is not None and schedule is not None:
        schedule.fill(run.R, p.iteration + 1)
    collector = make_collector(run)
    try:
        for data in collector:
            p.iteration += 1
            p.frames += config.num_envs * config.rollout_steps
            set_learning_rate(run.models, config.learning_rate_at(p.iteration))
            set_clip_epsilon(run.models, config.clip_epsilon_at(p.iteration))
            row = _iteration_row(run, data, update(config, run.models, data), p.iteration, p.frames)
            last = p.iteration >= config.iterations or run.out_of_time()
            screened = config.screens_at(p.iteration) or last
            if screened:
                results, score = screen(run)
                row.update(_screen_row(results, score))
                logger.info("iteration %d (R %s): screen %s, score %.3f", p.iteration,
                            row["degradation_r"] if run.R is not None else "nominal",
                            ", ".join(f"{k} NMAC {v['nmac_count'][0]:.2f}" for k, v in results.items()), score)
            row["wall_time_s"] = run.elapsed()
            writer.writerow(row)  # the row goes to disk before the checkpoint a resume restarts from
            fh.flush()
            if screened:
                _keep_screened(run, row, results, score)
            bar.update(1)
            bar.set_postfix(r=f"{row['reward_per_aircraft_step']:.4f}", nmac=row["train_nmac_per_episode"] or "-")
            if last:
                break
            if run.R is not None and schedule is not None:
                schedule.fill(run.R, p.iteration + 1)  # in place: the transform reads R
    finally:
        collector.shutdown()


def _train(
    config: TrainConfig, scenario: Any, eval_scenario: Scenario | None, resuming: bool
) -> TrainResult:
    run = _start_run(config, scenario, eval_scenario, resuming)
    start_iteration = run.progress.iteration
    bar = tqdm(total=config.iterations, initial=start_iteration, desc="train", unit="it",
               disable=not config.progress)
    fh = _open_metrics(run.metrics_path, run.columns, start_iteration if resuming else None)
    try:
        if not (start_iteration >= config.iterations or run.out_of_time()):
            _iterate(run, csv.DictWriter(fh, fieldnames=run.columns), fh, bar)
    finally:
        fh.close()
        bar.close()
    return _finish(run, start_iteration)


def _final_evaluation(run: _Run) -> dict[str, Any] | None:
    """The closing nominal evaluation of ``best.pt`` on the benchmark seeds (reported only)."""
    config = run.config
    if config.final_eval_episodes <= 0:
        return None
    result = evaluate(PPOPolicy.load(run.best_path), episodes=config.final_eval_episodes, seed=0,
                      scenario=run.eval_scenario, num_envs=min(50, config.final_eval_episodes),
                      progress=config.progress)
    result.to_csv(run.out / "final_evaluation.csv")
    return {
        "episodes": config.final_eval_episodes,
        "seed": 0,
        "note": "nominal, benchmark seeds; reported only, never used for selection",
        "summary": {k: list(v) for k, v in result.summary().items()},
    }


def _finish(run: _Run, start_iteration: int) -> TrainResult:
    """Confirm the candidates, evaluate ``best.pt``, write ``run.json`` and the curve."""
    config, p, lagrangian = run.config, run.progress, run.models.lagrangian
    wall = run.elapsed()
    selection = _confirm(config, run.pool, run.out, run.eval_scenario) if config.confirm_candidates > 0 else None
    final = _final_evaluation(run)
    record = {
        "config": run.config_dict,
        "seed": config.seed,
        "iterations": p.iteration,
        "frames": p.frames,
        "aircraft_steps_note": "frames count batch-row steps (each holds up to N aircraft)",
        "wall_time_s": wall,
        "resumed_from_iteration": start_iteration if run.resuming else None,
        "screen": {
            "every_iterations": config.eval_every,
            "episodes": config.eval_episodes,
            "seed": config.eval_seed,
            "conditions": [NOMINAL, *(condition_name(r) for r in config.selection_conditions())],
            "degraded_weight": config.selection_degraded_weight,
        },
        "best_score": p.best_score,
        "lagrangian": None if lagrangian is None else {
            "cost_limit": config.cost_limit,
            "final_multiplier": lagrangian.multiplier.value,
            "multiplier_lr": config.lagrangian_lr,
            "measured_on": "mean team cost of the training episodes that ended in each rollout",
        },
        "selection": selection,
        "final_evaluation": final,
    }
    atomic_write_text(run.out / "run.json", json.dumps(json_safe(record), indent=2))
    try:
        plot_training_curve(run.metrics_path, run.out / "training_curve.png")
    except ImportError:
        logger.warning("matplotlib is not installed; skipping the training-curve plot")
    return TrainResult(run.out, run.best_path, run.last_path, p.iteration, p.frames, wall, final, selection)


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
    entries += averaged_candidates(config.average_last, out, json_safe(asdict(config)))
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
        "rule": "lowest confirmed selection_score (uas_sep_env.apps.training.selection); "
        "candidates are the best screens, the last checkpoint and the weight averages of average_last",
        "episodes": config.confirm_episodes,
        "seed": config.confirm_seed,
        "conditions": [NOMINAL, *(condition_name(r) for r in r_values)],
        "adversary": "GNSSDegradationTransform(R, model='deterministic')",
        "degraded_weight": config.selection_degraded_weight,
        "chosen_iteration": best[1],
        "chosen_checkpoint": best[2].name if best[2] == last else f"{CANDIDATES_DIR}/{best[2].name}",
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



_make_env = make_env  # the name the schedule tests and older callers use
