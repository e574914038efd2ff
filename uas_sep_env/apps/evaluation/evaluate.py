"""Evaluate any policy, under any TorchRL transform stack, on N seeded episodes.

Episode ``i`` of a run with ``seed=s`` flies the traffic of seed ``s + i`` (row ``b`` of
round ``r`` is seeded with ``s + r * num_envs + b``), so the same seeds give the same
traffic for every policy and every transform stack (stages draw their random numbers from
the episode seeds, never from the env's generators). The episodes are flown by the shared
runner :func:`uas_sep_env.apps.evaluation.runner.run_episodes`.
"""

from __future__ import annotations

import csv
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import Compose, EnvBase, Transform, TransformedEnv
from tqdm.auto import tqdm

from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv
from uas_sep_env.scenario import Scenario
from uas_sep_env.simulator.core import ScenarioSource

from .records import METRICS, EpisodeRecord
from .runner import run_episodes

__all__ = ["EpisodeRecord", "EvaluationResult", "evaluate", "METRICS"]

logger = logging.getLogger(__name__)

TransformSpec = Transform | Callable[[], Transform]


@dataclass(frozen=True)
class EvaluationResult:
    """Per-episode records and their summary.

    Attributes:
        policy: Policy name.
        episodes: One :class:`EpisodeRecord` per episode, in seed order.
    """

    policy: str
    episodes: tuple[EpisodeRecord, ...]

    def summary(self) -> dict[str, tuple[float, float]]:
        """``metric -> (mean, standard error)`` over episodes (NaN entries skipped)."""
        out: dict[str, tuple[float, float]] = {}
        for name in METRICS:
            values = np.array([getattr(e, name) for e in self.episodes], dtype=np.float64)
            values = values[np.isfinite(values)]
            if values.size == 0:
                out[name] = (math.nan, math.nan)
            elif values.size == 1:
                out[name] = (float(values[0]), math.nan)
            else:
                out[name] = (
                    float(values.mean()),
                    float(values.std(ddof=1) / math.sqrt(values.size)),
                )
        return out

    def format_summary(self) -> str:
        """A human-readable summary, one metric a line, ``mean +/- SE``."""
        lines = [f"policy {self.policy}: {len(self.episodes)} episodes"]
        for name, (mean, se) in self.summary().items():
            if math.isnan(mean):
                continue
            lines.append(f"  {name:24s} {mean:10.4f} +/- {se:.4f}")
        return "\n".join(lines)

    def to_csv(self, path: str | Path, overwrite: bool = True) -> None:
        """Write the per-episode records as CSV (atomically; an existing file is replaced only
        with ``overwrite``, else ``FileExistsError``)."""
        from uas_sep_env.files import atomic_output

        names = [f.name for f in fields(EpisodeRecord)]
        with atomic_output(path, "--csv", overwrite) as tmp, tmp.open("w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=names)
            writer.writeheader()
            for e in self.episodes:
                writer.writerow(asdict(e))


def _build_transform(spec: Any) -> Transform:
    if isinstance(spec, Transform):
        return spec.clone()
    if callable(spec):
        t = spec()
        if not isinstance(t, Transform):
            raise TypeError(
                f"transform factory {spec!r} returned {type(t).__name__}, not a torchrl Transform"
            )
        return t
    raise TypeError(
        f"transforms must be torchrl Transforms or zero-arg factories, got {type(spec).__name__}"
    )


def _policy_fn(policy: Any) -> Callable[[TensorDictBase], TensorDictBase]:
    if not callable(policy):
        raise TypeError(f"policy must be callable on a TensorDict, got {type(policy).__name__}")
    return policy


def evaluate(
    policy: Any,
    episodes: int = 100,
    seed: int = 0,
    transforms: Sequence[TransformSpec] = (),
    num_envs: int | None = None,
    scenario: Scenario | ScenarioSource | str | Path | None = None,
    sensing_range_m: float = 750.0,
    num_intruders: int = 8,
    device: str | torch.device = "cpu",
    progress: bool = True,
    name: str | None = None,
) -> EvaluationResult:
    """Run ``policy`` for ``episodes`` seeded episodes, batched on :class:`UASSepTorchEnv`.

    Args:
        policy: Anything callable on a TensorDict that writes ``("agents", "action")``: a
            :class:`~uas_sep_env.baselines.Policy`, its ``as_module()``, a TorchRL actor.
            Its ``reset(seed)`` (if any) is called once with ``seed``.
        episodes: N >= 1.
        seed: Episode ``i`` flies the traffic of seed ``seed + i``.
        transforms: TorchRL transforms (cloned per round) or zero-arg factories, applied in
            order as ``TransformedEnv(env, Compose(...))`` (e.g. GNSS degradation, then an
            observation or action filter). Stage transforms draw their random numbers from
            the episode seeds, so episode ``i`` sees the same draws whatever the batching.
            Action-stage reports (``("next", "agents", "info", key, "overridden" |
            "infeasible")``) are aggregated over active-aircraft decisions.
        num_envs: Rows stepped together (default ``min(episodes, 50)``).
        scenario: Evaluation scenario (default: the fixed default scenario).
        sensing_range_m, num_intruders, device: As for the env.
        progress: Show a tqdm bar over episodes.
        name: Label for the result (default: the policy's ``name`` attribute).

    Returns:
        :class:`EvaluationResult` with one record per episode, in seed order.
    """
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise TypeError(f"seed must be an int, got {seed!r}")
    num_envs = min(episodes, 50) if num_envs is None else num_envs
    if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
    if isinstance(transforms, Transform) or not isinstance(transforms, Sequence):
        raise TypeError("transforms must be a sequence (list/tuple) of transforms or factories")
    act = _policy_fn(policy)
    if hasattr(policy, "reset"):
        policy.reset(seed)
    label = name if name is not None else str(getattr(policy, "name", type(policy).__name__))
    records: list[EpisodeRecord] = []
    rounds = math.ceil(episodes / num_envs)
    bar = tqdm(total=episodes, desc=f"evaluate {label}", unit="ep", disable=not progress, leave=False)
    with torch.no_grad():
        for r in range(rounds):
            rows = min(num_envs, episodes - r * num_envs)
            base = UASSepTorchEnv(num_envs=rows, scenario=scenario, sensing_range_m=sensing_range_m,
                                  num_intruders=num_intruders, device=device)
            env: EnvBase = base
            if transforms:
                env = TransformedEnv(base, Compose(*[_build_transform(t) for t in transforms]))
            first = seed + r * num_envs
            done, _ = run_episodes(env, base, act, [first + b for b in range(rows)],
                                   on_finished=lambda batch: bar.update(len(batch)))
            records.extend(done)
    bar.close()
    return EvaluationResult(policy=label, episodes=tuple(records))
