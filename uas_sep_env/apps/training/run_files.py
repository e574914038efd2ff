"""The files of a training run: the out-dir guard and atomic writes.

A run folder holds :data:`RUN_OUTPUTS` (and ``candidates/``). :func:`prepare_out_dir`
refuses a folder that already holds any of them unless the caller asks to start fresh
(``overwrite``: the previous outputs are deleted, nothing else in the folder is touched) or
to continue (``resume``: ``last.pt`` must exist). Checkpoints, ``run.json`` and the trainer
state are written atomically (:func:`atomic_write`: a temporary file in the same folder,
flushed and ``fsync``-ed, then ``os.replace``), so a run killed at any moment leaves either
the previous file or the new one, never a truncated one.
"""

from __future__ import annotations

import io
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from uas_sep_env.files import replaced_atomically

__all__ = [
    "RUN_OUTPUTS",
    "CANDIDATES_DIR",
    "OutDirNotEmptyError",
    "existing_outputs",
    "prepare_out_dir",
    "atomic_write",
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_torch_save",
]

RUN_OUTPUTS: tuple[str, ...] = (
    "metrics.csv",
    "best.pt",
    "last.pt",
    "trainer_state.pt",
    "run.json",
    "selection.csv",
    "final_evaluation.csv",
    "training_curve.png",
)
"""Files a training run writes into its ``out_dir``."""

CANDIDATES_DIR = "candidates"
"""Sub-folder of the confirmation candidates (``iter_NNNNNN.pt``)."""


def iteration_checkpoint(folder: str | Path, iteration: int) -> Path:
    """The checkpoint file of ``iteration`` in ``folder`` (``iter_NNNNNN.pt``, six digits at
    least; :func:`checkpoint_iteration` reads the number back)."""
    return Path(folder) / f"iter_{iteration:06d}.pt"


def checkpoint_iteration(path: str | Path) -> int:
    """The iteration of an :func:`iteration_checkpoint` file, from its name."""
    return int(Path(path).stem.removeprefix("iter_"))


class OutDirNotEmptyError(FileExistsError):
    """The out-dir already holds the outputs of a run and neither overwrite nor resume was asked."""


def existing_outputs(out: Path) -> list[str]:
    """Names of the run outputs already in ``out`` (empty if none or no folder)."""
    out = Path(out)
    found = [name for name in RUN_OUTPUTS if (out / name).exists()]
    if (out / CANDIDATES_DIR).is_dir() and any((out / CANDIDATES_DIR).iterdir()):
        found.append(CANDIDATES_DIR + "/")
    return found


def prepare_out_dir(out: Path, overwrite: bool = False, resume: bool = False) -> bool:
    """Check (and for ``overwrite`` clear) the run folder; create it.

    Args:
        out: The run's ``out_dir``.
        overwrite: Delete previous run outputs and start fresh.
        resume: Continue the run whose ``last.pt`` is in ``out``.

    Returns:
        Whether the run resumes.

    Raises:
        ValueError: both ``overwrite`` and ``resume``.
        OutDirNotEmptyError: ``out`` holds run outputs and neither flag is given.
        FileNotFoundError: ``resume`` without a ``last.pt`` in ``out``.
    """
    if overwrite and resume:
        raise ValueError("overwrite and resume exclude each other: start fresh or continue, not both")
    out = Path(out)
    found = existing_outputs(out)
    if resume:
        if not (out / "last.pt").is_file():
            raise FileNotFoundError(f"cannot resume: {out / 'last.pt'} does not exist")
        return True
    if found and not overwrite:
        raise OutDirNotEmptyError(
            f"out_dir {out} already holds the outputs of a training run ({', '.join(found)}); "
            "training there would replace them. Pass --overwrite (overwrite=True) to delete them "
            "and start fresh, --resume (resume=True) to continue from last.pt, or choose another "
            "--out-dir"
        )
    for name in found:
        target = out / name.rstrip("/")
        if target.is_dir():
            shutil.rmtree(target)
        else:
            target.unlink()
    out.mkdir(parents=True, exist_ok=True)
    return False


def atomic_write(path: str | Path, write: Callable[[Path], Any]) -> Path:
    """Write ``path`` atomically: ``write(tmp)`` fills a temporary file in the same folder,
    which is ``fsync``-ed and renamed over ``path`` (``os.replace``); see
    :func:`uas_sep_env.files.replaced_atomically`. If ``write`` raises, ``path`` is untouched
    and the temporary file is removed."""
    path = Path(path)
    with replaced_atomically(path) as tmp:
        write(tmp)
    return path


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """:func:`atomic_write` of ``data``."""
    return atomic_write(path, lambda tmp: tmp.write_bytes(data))


def atomic_write_text(path: str | Path, text: str) -> Path:
    """:func:`atomic_write` of UTF-8 ``text``."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_torch_save(path: str | Path, obj: Any) -> Path:
    """``torch.save(obj)`` into ``path`` atomically (``obj`` must load with
    ``torch.load(..., weights_only=True)``: tensors, numbers, strings, lists, dicts)."""
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    return atomic_write_bytes(path, buffer.getvalue())
