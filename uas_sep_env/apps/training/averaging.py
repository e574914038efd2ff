"""Weight averages of the last screened checkpoints, as extra selection candidates.

Late in a run the learning rate is small and successive policies scatter around a common
solution: the periodic screens of a 15-minute run move between ~0.3 and ~2 NMAC/episode from
one checkpoint to the next (docs/baselines.md). The uniform average of the weights of the
last ``K`` screened checkpoints (stochastic weight averaging, Izmailov et al. 2018) lies near
the centre of that scatter. ``TrainConfig.average_last = (K, ...)`` keeps the last ``max(K)``
screened checkpoints in ``candidates/snapshots/`` and, at the confirmation, offers each average as one
more candidate, confirmed on the same validation episodes and chosen by the same rule as the
screened checkpoints (so an average is kept only when it confirms better).

Every floating-point tensor of the actor's and the critic's state is averaged in float32,
``torch.stack(tensors).mean(0)``; other entries (none today) are taken from the newest
checkpoint.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from uas_sep_env.apps.training.run_files import CANDIDATES_DIR, atomic_write, checkpoint_iteration, iteration_checkpoint
from uas_sep_env.baselines.ppo import load_checkpoint, save_checkpoint

__all__ = ["SNAPSHOTS_DIR", "keep_snapshot", "latest_snapshots", "average_checkpoints",
           "average_path", "averaged_candidates"]

logger = logging.getLogger(__name__)

SNAPSHOTS_DIR = f"{CANDIDATES_DIR}/snapshots"
"""Sub-folder of a run holding its last screened checkpoints (``iter_<iteration>.pt``; inside
the candidates folder, so ``overwrite`` clears it with them)."""


def average_path(folder: Path, count: int) -> Path:
    """The candidate file of the average of the last ``count`` snapshots in ``folder``."""
    return Path(folder) / f"average_last_{count:03d}.pt"


def _by_iteration(folder: Path) -> list[Path]:
    """The snapshot files of ``folder``, oldest iteration first (by the number in the name,
    so 1,000,000 sorts after 999,999)."""
    return sorted(Path(folder).glob("iter_*.pt"), key=checkpoint_iteration)


def latest_snapshots(folder: Path, count: int) -> list[Path]:
    """The newest ``count`` snapshot files of ``folder``, oldest first (fewer if fewer exist)."""
    files = _by_iteration(folder)
    return files[-count:] if count > 0 else []


def keep_snapshot(folder: Path, iteration: int, write: Any, keep: int) -> None:
    """Write the snapshot of ``iteration`` with ``write(path)`` and delete all but the newest
    ``keep`` snapshot files of ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    write(iteration_checkpoint(folder, iteration))
    for stale in _by_iteration(folder)[:-keep]:
        stale.unlink(missing_ok=True)


def _mean_state(states: Sequence[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """The entrywise mean of floating-point tensors; other entries from the newest state."""
    newest = states[-1]
    return {key: torch.stack([s[key] for s in states]).mean(0) if value.is_floating_point() else value
            for key, value in newest.items()}


def average_checkpoints(paths: Sequence[Path], out: Path, extra: dict[str, Any]) -> Path:
    """Write to ``out`` the checkpoint whose actor and critic weights are the means of those
    of ``paths`` (each loaded weights-only and verified; same layout and network sizes).

    Args:
        paths: Two or more checkpoints of one run (:func:`save_checkpoint` files).
        out: Destination ``.pt``.
        extra: Metadata stored with it (the averaged files' names are added as ``averaged``).

    Raises:
        ValueError: fewer than two paths, a checkpoint without a critic, or checkpoints of
            different layouts or network sizes.
    """
    if len(paths) < 2:
        raise ValueError(f"average_checkpoints needs at least 2 checkpoints, got {len(paths)}")
    loaded = [load_checkpoint(path) for path in paths]
    actors, critics = [a for a, _, _ in loaded], [c for _, c, _ in loaded]
    if any(c is None for c in critics):
        raise ValueError("average_checkpoints needs checkpoints with a critic (training checkpoints)")
    shapes = {tuple((k, tuple(v.shape)) for k, v in a.state_dict().items()) for a in actors}
    if len(shapes) != 1:
        raise ValueError(f"checkpoints {[p.name for p in paths]} have different network shapes")
    actor, critic = actors[-1], critics[-1]
    assert critic is not None
    with torch.no_grad():
        actor.load_state_dict(_mean_state([a.state_dict() for a in actors]))
        critic.load_state_dict(_mean_state([c.state_dict() for c in critics if c is not None]))
    meta = {**extra, "averaged": [Path(p).name for p in paths]}
    atomic_write(Path(out), lambda tmp: save_checkpoint(tmp, actor, critic, extra=meta))
    return Path(out)


def averaged_candidates(counts: Sequence[int], run_folder: Path,
                        config_record: dict[str, Any]) -> list[tuple[int, Path, float | None]]:
    """For each ``K`` of ``counts`` (``TrainConfig.average_last``), the average of the run's
    last ``K`` snapshots written as a candidate, ``(iteration of the newest, path, None)``
    (no screen score); a ``K`` with fewer than ``K`` snapshots is skipped (logged).

    Args:
        counts: The ``K`` values.
        run_folder: The run's ``out_dir``.
        config_record: The run's config as plain data (stored in each average's metadata).
    """
    entries: list[tuple[int, Path, float | None]] = []
    for count in counts:
        files = latest_snapshots(Path(run_folder) / SNAPSHOTS_DIR, count)
        if len(files) < count:
            logger.warning("average_last %d skipped: only %d screened checkpoints", count, len(files))
            continue
        iteration = checkpoint_iteration(files[-1])
        path = average_checkpoints(files, average_path(Path(run_folder) / CANDIDATES_DIR, count),
                                   {"config": config_record, "iteration": iteration, "average_last": count})
        entries.append((iteration, path, None))
    return entries
