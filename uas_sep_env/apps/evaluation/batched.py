"""Fly several settings of one policy in one batch: the stacks differ only in ``R`` / ``R_max``.

A sweep's or a study's settings often differ only in the degradation intensity and the
filter's assumed bound. :func:`fly_stacks` gives each setting ``episodes`` rows of one
:class:`~uas_sep_env.adapters.envs.torchrl_env.UASSepTorchEnv` (row ``k`` of every setting flies the
traffic of seed ``seed + k``) and builds each stage once with per-row ``R`` / ``R_max``
tensors (:meth:`~uas_sep_env.stages.stack.StageStack.batched_stages`). Stages draw their
random numbers from the rows' episode seeds, so every record equals the one the setting
gives flown alone by :func:`~uas_sep_env.apps.evaluation.evaluate` (tested), while one large batch
costs far less per episode than several small ones.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torchrl.envs import Compose, EnvBase, TransformedEnv

from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv
from uas_sep_env.stages.stack import StageStack

from .evaluate import _policy_fn
from .records import EpisodeRecord
from .runner import run_episodes

__all__ = ["fly_stacks", "batch_groups"]


def batch_groups(stacks: Sequence[StageStack], episodes: int, rows: int) -> list[list[int]]:
    """Indices of ``stacks`` in batches of stacks that differ only in ``R`` / ``R_max``, each
    batch at most ``max(rows // episodes, 1)`` stacks, in the order of their first stack."""
    if isinstance(rows, bool) or not isinstance(rows, int) or rows < 1:
        raise ValueError(f"rows must be an int >= 1, got {rows!r}")
    per_batch = max(rows // episodes, 1)
    groups: list[list[int]] = []
    for i, stack in enumerate(stacks):
        for group in groups:
            if len(group) < per_batch and stacks[group[0]].same_but_intensities(stack):
                group.append(i)
                break
        else:
            groups.append([i])
    return groups


def fly_stacks(policy: Any, stacks: Sequence[StageStack], episodes: int, seed: int = 0, *,
               scenario: Any = None, sensing_range_m: float = 750.0, num_intruders: int = 8,
               device: str | torch.device = "cpu") -> list[tuple[EpisodeRecord, ...]]:
    """Fly ``episodes`` seeded episodes of ``policy`` under each stack, all in one batch.

    Args:
        policy: As for :func:`~uas_sep_env.apps.evaluation.evaluate` (its ``reset(seed)``, if
            any, is called once).
        stacks: Settings that differ only in ``R`` / ``R_max``.
        episodes: Episodes per setting (>= 1); the batch has ``episodes * len(stacks)`` rows.
        seed: Episode ``k`` of every setting flies the traffic of seed ``seed + k``.
        scenario, sensing_range_m, num_intruders, device: As for the env.

    Returns:
        One tuple of records per stack, in seed order.
    """
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise TypeError(f"seed must be an int, got {seed!r}")
    from uas_sep_env.stages.torchrl import StageTransform

    stages = StageStack.batched_stages(list(stacks), repeat=episodes)
    base = UASSepTorchEnv(num_envs=episodes * len(stacks), scenario=scenario, sensing_range_m=sensing_range_m,
                          num_intruders=num_intruders, device=device)
    env: EnvBase = TransformedEnv(base, Compose(*[StageTransform(s) for s in stages])) if stages else base
    act = _policy_fn(policy)
    if hasattr(policy, "reset"):
        policy.reset(seed)
    seeds = [seed + k for _ in stacks for k in range(episodes)]
    with torch.inference_mode():
        done, _ = run_episodes(env, base, act, seeds)
    return [tuple(done[i * episodes:(i + 1) * episodes]) for i in range(len(stacks))]
