"""The frozen, validated PPO training configuration (``uas-sep train`` flags set its fields)."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import torch

from uas_sep_env.apps.training.schedule import SCHEDULES, DegradationSchedule
from uas_sep_env.constants import NMAC_DISTANCE_M
from uas_sep_env.simulator.sensing import KERNELS
from uas_sep_env.stages import stage_names
from uas_sep_env.validation import (
    check_choice,
    check_nonnegative,
    check_number,
    check_positive,
    check_unit_interval,
)

__all__ = ["TrainConfig", "BENCHMARK_SEEDS", "DEFAULT_SELECTION_R", "TRAIN_THREATS", "LEGACY_THREATS"]

LEGACY_THREATS: dict[str, str] = {"deterministic": "adversarial", "probabilistic": "contamination"}
"""The paper's names of the threat models (still accepted; the shipped robust checkpoint's
lineage records ``"probabilistic"``)."""


def train_threats() -> tuple[str, ...]:
    """Threat models a run may train under: every registered one, and the legacy names."""
    return (*stage_names("threat"), *LEGACY_THREATS)


TRAIN_THREATS = train_threats()

BENCHMARK_SEEDS = range(0, 100)
"""Traffic seeds of the published benchmark tables; no selection evaluation may use them."""

DEFAULT_SELECTION_R: tuple[float, ...] = (1.0, 0.5)
"""Deterministic-adversary intensities scored beside nominal when training under degradation."""


def _check_int(value: Any, name: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
    return value


def _seed_ranges_overlap(a: int, n: int, b: int, m: int) -> bool:
    return a < b + m and b < a + n


@dataclass(frozen=True)
class TrainConfig:
    """PPO training configuration (all durations in seconds, all counts ints).

    Args:
        seed: Seeds network initialisation, action sampling, the training traffic and the
            degradation transform's generator (same seed, same run).
        num_envs: Airspaces stepped together (B).
        rollout_steps: Steps per airspace per iteration (T); a batch is ``B * T`` frames.
        iterations: Upper bound on PPO iterations (also the length of a ``"linear"``
            degradation schedule's run, see ``degradation_ramp_fraction``).
        max_wall_time_s: Stop after this much training wall time (``None``: no limit). A
            resumed run counts the time of the run it continues.
        learning_rate, gamma, gae_lambda, clip_epsilon, entropy_coef, critic_coef: PPO.
        lr_end_fraction: The learning rate falls linearly from ``learning_rate`` at iteration
            1 to ``lr_end_fraction * learning_rate`` at iteration ``iterations`` (in [0, 1];
            1, the default, keeps it constant; see :meth:`learning_rate_at`). The schedule
            counts iterations, never wall time, so a run is the same whatever the load.
        clip_end_fraction, clip_decay_start: PPO's clip stays ``clip_epsilon`` up to the
            fraction ``clip_decay_start`` of ``iterations`` (in [0, 1], default 0), then falls
            linearly to ``clip_end_fraction * clip_epsilon`` at ``iterations`` (in (0, 1];
            1, the default, keeps it constant; see :meth:`clip_epsilon_at`): smaller policy
            steps late in a run, where the learning rate alone leaves the policy swinging.
        epochs: Passes over each batch; minibatch_size: aircraft-steps per gradient step.
        max_grad_norm: Gradient clipping.
        embed_dim, num_heads: Network size.
        fast_tanh: Train with :func:`~uas_sep_env.baselines.network.fast_tanh` (the same
            activation by ``2 sigmoid(2x) - 1``, within 3e-7 of ``torch.tanh``; the activation
            is cheaper on CPU, an iteration not measurably); screens, checkpoints and every
            evaluation use ``torch.tanh``.
            ``False`` (default) keeps runs bit-identical to earlier releases.
        fixed_scenario_fraction: Share of training episodes that fly the default scenario;
            the rest are drawn from :class:`RandomScenarios` (diversity).
        nmac_entry_penalty, slow_flight_weight, fast_flight_weight: The training reward's
            one-off NMAC penalty and off-cruise weights (see
            :class:`~uas_sep_env.reward.SeparationReward`).
        conflict_penalty, conflict_radius_m: The training reward's proximity ramp: a penalty
            per second from ``conflict_penalty`` at 100 m falling linearly to 0 at
            ``conflict_radius_m`` (m, in (100, 1e5]; the defaults are
            :class:`~uas_sep_env.reward.SeparationReward`'s, 0.1 and 300 m). The reward's
            other terms keep their defaults. Evaluation always scores with the env's own
            statistics.
        init_checkpoint: ``None`` starts from fresh networks (``hold_bias`` sets the actor's
            initial preference for *hold*); a checkpoint path warm-starts actor and critic
            from it (``embed_dim``/``num_heads`` must match it).
        degradation_r: ``None`` trains on nominal observations; a value in [0, 1] trains
            under ``GNSSDegradationTransform(R, model=degradation_model)`` with ``R`` the
            ``(num_envs,)`` tensor the schedule fills (this value is its final/constant R).
        degradation_model: A registered threat model: ``"contamination"`` (R-contamination,
            the default: each aircraft's row is, independently with probability R each step,
            the fully adversarial observation), ``"adversarial"``, ``"uniform"``, ...; the
            paper's names ``"probabilistic"``/``"deterministic"`` are accepted.
        degradation_schedule: ``"constant"`` (R = ``degradation_r``) or ``"linear"`` (from
            ``degradation_r_start`` to ``degradation_r`` over the first
            ``degradation_ramp_fraction`` of ``iterations``, then constant).
        degradation_r_start: First R of a linear schedule, in [0, 1].
        degradation_ramp_fraction: Share of ``iterations`` the linear ramp lasts, in (0, 1].
        degradation_row_fraction: Share of the ``num_envs`` rows trained under degradation,
            in (0, 1]; the other rows see nominal observations (R = 0), so every batch
            mixes both. 1 (default) degrades every row.
        eval_every: Screen the deterministic policy every this many iterations.
        eval_start_iteration: No screen before this iteration (0: from the first ``eval_every``);
            the last iteration is always screened. Early policies cannot win the selection,
            so a short run saves their screens.
        eval_episodes: Episodes per condition of each periodic screen (seeds ``eval_seed``+).
        eval_seed: First traffic seed of the periodic screens.
        selection_r: Deterministic-adversary intensities (paper adversary,
            ``GNSSDegradationTransform(R, model="deterministic")``, each in (0, 1]) scored
            beside nominal observations in the screens and the confirmation. ``None``:
            ``(1.0, 0.5)`` when training under degradation, ``()`` (nominal only) otherwise.
        selection_degraded_weight: Weight of the mean NMAC/episode over ``selection_r`` in
            the selection score (see :func:`uas_sep_env.apps.training.selection.selection_score`).
        confirm_candidates: How many of the best-screened checkpoints (plus the last one)
            are re-evaluated on ``confirm_episodes`` validation episodes at the end; the best
            confirmed one becomes ``best.pt``. 0 keeps the best screen as ``best.pt``.
        average_last: Weight averages offered to the confirmation beside the screened
            checkpoints: for each ``K`` (an int >= 2), the mean of the weights of the last
            ``K`` screened checkpoints (:mod:`uas_sep_env.apps.training.averaging`). ``()``
            (default): none. Needs ``confirm_candidates >= 1``.
        confirm_episodes: Episodes per condition of the confirmation (>= 1).
        confirm_seed: First traffic seed of the confirmation (validation seeds; disjoint
            from the screen seeds and the benchmark seeds 0-99).
        final_eval_episodes: Episodes of the closing nominal evaluation of ``best.pt`` on
            the benchmark seeds 0+ (reported in ``run.json``, never used to select; 0 skips it).
        cost_limit: ``None`` trains plain PPO; a number ``C >= 0`` trains PPO-Lagrangian
            with the constraint "mean episode cost (team sum of :mod:`uas_sep_env.cost`,
            the NMAC count by default) <= C": a cost critic beside the value critic, the
            cost advantage by GAE, the penalised advantage ``(A_r - lambda A_c) / (1 +
            lambda)`` and a learned multiplier (:mod:`uas_sep_env.apps.training.lagrangian`).
        lagrangian_multiplier_init: Initial ``lambda`` (>= 0; needs ``cost_limit``).
        lagrangian_lr: Step of the multiplier's projected ascent per unit of episode cost
            above the limit, per iteration (> 0; needs ``cost_limit``).
        lagrangian_upper_bound: Largest ``lambda`` (``None``: unbounded; needs ``cost_limit``).
        num_threads: ``torch.set_num_threads`` for the run.
        device: Where the training envs, the networks and the PPO update run (``"cpu"``,
            ``"cuda"``, ``"cuda:<n>"``); screens, the confirmation and the final evaluation
            fly a CPU copy of the actor on the CPU envs, so their figures do not depend on it.
        kernel: The training simulator's kernel (``"auto"``, ``"torch"``, ``"fused"``; as
            for ``UASSepTorchEnv``; ``"auto"`` is the fused one on the CPU).
        out_dir: Output folder.
        progress: Show tqdm bars.
    """

    seed: int = 0
    num_envs: int = 64
    rollout_steps: int = 32
    iterations: int = 10_000
    max_wall_time_s: float | None = 45 * 60.0
    learning_rate: float = 5e-4
    lr_end_fraction: float = 1.0
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_epsilon: float = 0.2
    clip_end_fraction: float = 1.0
    clip_decay_start: float = 0.0
    entropy_coef: float = 0.001
    critic_coef: float = 0.5
    epochs: int = 2
    minibatch_size: int = 8192
    max_grad_norm: float = 1.0
    embed_dim: int = 64
    num_heads: int = 4
    fast_tanh: bool = False
    fixed_scenario_fraction: float = 0.5
    nmac_entry_penalty: float = 30.0
    slow_flight_weight: float = 0.03
    fast_flight_weight: float = 0.015
    conflict_penalty: float = 0.1
    conflict_radius_m: float = 300.0
    hold_bias: float = 3.0
    init_checkpoint: str | None = None
    degradation_r: float | None = None
    degradation_model: str = "contamination"
    degradation_schedule: str = "constant"
    degradation_r_start: float = 0.0
    degradation_ramp_fraction: float = 0.5
    degradation_row_fraction: float = 1.0
    eval_every: int = 10
    eval_start_iteration: int = 0
    eval_episodes: int = 10
    eval_seed: int = 1_000_000
    selection_r: tuple[float, ...] | None = None
    selection_degraded_weight: float = 0.01
    confirm_candidates: int = 3
    average_last: tuple[int, ...] = ()
    confirm_episodes: int = 100
    confirm_seed: int = 2_000_000
    final_eval_episodes: int = 100
    cost_limit: float | None = None
    lagrangian_multiplier_init: float = 0.0
    lagrangian_lr: float = 0.05
    lagrangian_upper_bound: float | None = None
    num_threads: int = 1
    device: str = "cpu"
    kernel: str = "auto"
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
            "confirm_episodes",
            "num_threads",
        ):
            _check_int(getattr(self, name), name, 1)
        for name in ("seed", "eval_seed", "confirm_seed", "final_eval_episodes", "confirm_candidates",
                     "eval_start_iteration"):
            _check_int(getattr(self, name), name, 0)
        for name in ("learning_rate", "clip_epsilon", "max_grad_norm"):
            check_positive(getattr(self, name), name)
        for name in (
            "entropy_coef",
            "critic_coef",
            "nmac_entry_penalty",
            "slow_flight_weight",
            "fast_flight_weight",
            "conflict_penalty",
            "hold_bias",
            "selection_degraded_weight",
        ):
            check_nonnegative(getattr(self, name), name)
        if not isinstance(self.fast_tanh, bool):
            raise TypeError(f"fast_tanh must be a bool, got {self.fast_tanh!r}")
        for name in ("gamma", "gae_lambda", "fixed_scenario_fraction", "lr_end_fraction", "clip_decay_start"):
            check_unit_interval(getattr(self, name), name)
        check_number(self.conflict_radius_m, "conflict_radius_m", NMAC_DISTANCE_M, 1e5, "m", low_open=True)
        check_positive(self.clip_end_fraction, "clip_end_fraction")
        check_unit_interval(self.clip_end_fraction, "clip_end_fraction")
        if self.max_wall_time_s is not None:
            check_positive(self.max_wall_time_s, "max_wall_time_s")
        check_choice(self.degradation_model, "degradation_model", train_threats())
        check_choice(self.degradation_schedule, "degradation_schedule", SCHEDULES)
        if self.degradation_r is None:
            if self.degradation_schedule != "constant":
                raise ValueError(
                    f"degradation_schedule={self.degradation_schedule!r} needs degradation_r "
                    "(the schedule's final R, in [0, 1]); got degradation_r=None (nominal training)"
                )
            if self.degradation_row_fraction != 1.0:
                raise ValueError(
                    f"degradation_row_fraction={self.degradation_row_fraction!r} needs degradation_r; "
                    "got degradation_r=None (nominal training)"
                )
        else:
            # Validates degradation_r, _r_start, _ramp_fraction and _row_fraction.
            self.schedule()
        self._check_average_last()
        if self.selection_r is not None:
            if isinstance(self.selection_r, str) or not isinstance(self.selection_r, tuple | list):
                raise TypeError(
                    f"selection_r must be None or a sequence of R values in (0, 1], got {self.selection_r!r}"
                )
            values = tuple(check_unit_interval(r, "selection_r") for r in self.selection_r)
            for r in values:
                if r <= 0.0:
                    raise ValueError(f"selection_r values must be in (0, 1] (0 is nominal, always scored), got {r}")
            if len(set(values)) != len(values):
                raise ValueError(f"selection_r values must be distinct, got {values}")
            object.__setattr__(self, "selection_r", values)
        self._check_lagrangian()
        self._check_seed_ranges()
        if self.init_checkpoint is not None and (
            not isinstance(self.init_checkpoint, str) or not self.init_checkpoint
        ):
            raise ValueError(
                f"init_checkpoint must be None or a checkpoint path string, got {self.init_checkpoint!r}"
            )
        self._check_device()
        if not isinstance(self.out_dir, str) or not self.out_dir:
            raise ValueError(f"out_dir must be a non-empty path string, got {self.out_dir!r}")

    def _check_device(self) -> None:
        if not isinstance(self.device, str):
            raise TypeError(f"device must be a device string such as 'cpu' or 'cuda:0', got {self.device!r}")
        try:
            kind = torch.device(self.device).type
        except RuntimeError as exc:
            raise ValueError(f"device must be 'cpu', 'cuda' or 'cuda:<n>', got {self.device!r}") from exc
        if kind not in ("cpu", "cuda"):
            raise ValueError(f"device must be 'cpu', 'cuda' or 'cuda:<n>', got {self.device!r}")
        check_choice(self.kernel, "kernel", KERNELS)

    def _check_lagrangian(self) -> None:
        check_nonnegative(self.lagrangian_multiplier_init, "lagrangian_multiplier_init")
        check_positive(self.lagrangian_lr, "lagrangian_lr")
        if self.lagrangian_upper_bound is not None:
            check_nonnegative(self.lagrangian_upper_bound, "lagrangian_upper_bound")
            if self.lagrangian_upper_bound < self.lagrangian_multiplier_init:
                raise ValueError(
                    f"lagrangian_upper_bound={self.lagrangian_upper_bound!r} is below "
                    f"lagrangian_multiplier_init={self.lagrangian_multiplier_init!r}"
                )
        if self.cost_limit is not None:
            check_nonnegative(self.cost_limit, "cost_limit")
            return
        defaults = {"lagrangian_multiplier_init": 0.0, "lagrangian_lr": 0.05, "lagrangian_upper_bound": None}
        for name, default in defaults.items():
            if getattr(self, name) != default:
                raise ValueError(
                    f"{name}={getattr(self, name)!r} needs cost_limit (PPO-Lagrangian's episode-cost "
                    "limit); got cost_limit=None (plain PPO)"
                )

    def _check_average_last(self) -> None:
        value = self.average_last
        if isinstance(value, str) or not isinstance(value, tuple | list):
            raise TypeError(f"average_last must be a sequence of ints >= 2, got {value!r}")
        counts = tuple(_check_int(k, "average_last entries", 2) for k in value)
        if len(set(counts)) != len(counts):
            raise ValueError(f"average_last entries must be distinct, got {counts}")
        if counts and self.confirm_candidates == 0:
            raise ValueError("average_last needs the confirmation (confirm_candidates >= 1): "
                             "averages are chosen only on the validation episodes")
        object.__setattr__(self, "average_last", counts)

    def _check_seed_ranges(self) -> None:
        bench = (BENCHMARK_SEEDS.start, len(BENCHMARK_SEEDS))
        screen = (self.eval_seed, self.eval_episodes)
        confirm = (self.confirm_seed, self.confirm_episodes)
        if _seed_ranges_overlap(*screen, *bench):
            raise ValueError(
                f"eval_seed={self.eval_seed} with eval_episodes={self.eval_episodes} overlaps the "
                "benchmark seeds 0-99; use seeds >= 100 (default 1000000)"
            )
        if self.confirm_candidates > 0:
            if _seed_ranges_overlap(*confirm, *bench):
                raise ValueError(
                    f"confirm_seed={self.confirm_seed} with confirm_episodes={self.confirm_episodes} "
                    "overlaps the benchmark seeds 0-99; use seeds >= 100 (default 2000000)"
                )
            if _seed_ranges_overlap(*confirm, *screen):
                raise ValueError(
                    f"confirmation seeds [{self.confirm_seed}, {self.confirm_seed + self.confirm_episodes}) "
                    f"overlap the screen seeds [{self.eval_seed}, {self.eval_seed + self.eval_episodes})"
                )

    def learning_rate_at(self, iteration: int) -> float:
        """The learning rate of iteration ``iteration`` (1-based): linear from
        ``learning_rate`` at 1 to ``lr_end_fraction * learning_rate`` at ``iterations``
        (constant past it, and for ``lr_end_fraction == 1``)."""
        progress = self._progress(iteration)
        if self.lr_end_fraction == 1.0 or self.iterations == 1:
            return self.learning_rate
        return self.learning_rate * (1.0 - progress * (1.0 - self.lr_end_fraction))

    def _progress(self, iteration: int) -> float:
        """How far iteration ``iteration`` (1-based, checked) is through ``iterations``: 0 at
        the first, 1 at the last and past it (0 for a one-iteration run)."""
        _check_int(iteration, "iteration", 1)
        return 0.0 if self.iterations == 1 else min(1.0, (iteration - 1) / (self.iterations - 1))

    def clip_epsilon_at(self, iteration: int) -> float:
        """PPO's clip of iteration ``iteration`` (1-based): ``clip_epsilon`` up to iteration
        ``1 + clip_decay_start * (iterations - 1)``, then linear to ``clip_end_fraction *
        clip_epsilon`` at ``iterations`` (constant past it, and for ``clip_end_fraction == 1``)."""
        progress = self._progress(iteration)
        if self.clip_end_fraction == 1.0 or self.iterations == 1 or self.clip_decay_start == 1.0:
            return self.clip_epsilon
        late = max(0.0, (progress - self.clip_decay_start) / (1.0 - self.clip_decay_start))
        return self.clip_epsilon * (1.0 - late * (1.0 - self.clip_end_fraction))

    def screens_at(self, iteration: int) -> bool:
        """Whether the periodic screen runs after iteration ``iteration`` (the last
        iteration of a run is screened whatever this says)."""
        return iteration % self.eval_every == 0 and iteration >= self.eval_start_iteration

    def schedule(self) -> DegradationSchedule | None:
        """The degradation schedule (``None`` for nominal training)."""
        if self.degradation_r is None:
            return None
        return DegradationSchedule(
            kind=self.degradation_schedule,
            r_end=self.degradation_r,
            r_start=self.degradation_r_start,
            ramp_fraction=self.degradation_ramp_fraction,
            iterations=self.iterations,
            row_fraction=self.degradation_row_fraction,
        )

    def selection_conditions(self) -> tuple[float, ...]:
        """The deterministic-adversary R values scored beside nominal (resolves ``None``)."""
        if self.selection_r is not None:
            return tuple(self.selection_r)
        return DEFAULT_SELECTION_R if self.degradation_r is not None else ()

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """Build from plain data (lists become tuples); unknown keys are a ``TypeError``."""
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise TypeError(f"unknown TrainConfig keys {sorted(unknown)}; known: {sorted(known)}")
        return cls(**data)
