"""What a resumed training run restores: the counters and candidates kept in ``last.pt``,
the optimiser state in ``trainer_state.pt``, the rows of ``metrics.csv`` up to that
checkpoint, and the config fields a resume may change."""

from __future__ import annotations

import csv
import io
import logging
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import torch

from uas_sep_env.apps.training.config import TrainConfig
from uas_sep_env.apps.training.run_files import atomic_write_text
from uas_sep_env.apps.training.selection import Candidate
from uas_sep_env.baselines.network import AttentionNetwork
from uas_sep_env.baselines.ppo import load_checkpoint
from uas_sep_env.files import json_safe

__all__ = ["RESUMABLE_FIELDS"]  # the helpers are the trainer's (uas_sep_env.apps.training.ppo)

logger = logging.getLogger(__name__)

RESUMABLE_FIELDS = frozenset(
    {"iterations", "max_wall_time_s", "progress", "num_threads", "device", "final_eval_episodes", "out_dir"}
)
"""Config fields a resumed run may change; every other field must equal the saved run's."""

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
    defaults = {f.name: f.default for f in fields(TrainConfig)}
    older = ("device", "kernel", "lr_end_fraction", "fast_tanh", "eval_start_iteration", "clip_end_fraction",
             "clip_decay_start", "conflict_penalty", "conflict_radius_m")  # older runs lack them
    saved = {**{k: defaults[k] for k in older}, **dict(meta["config"])}
    current = json_safe(asdict(config))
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


