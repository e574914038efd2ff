"""Evaluate any policy, under any TorchRL transform stack, on N seeded episodes.

Episode ``i`` of a run with ``seed=s`` flies the traffic of seed ``s + i`` (row ``b`` of
round ``r`` is seeded with ``s + r * num_envs + b``), so the same seeds give the same
traffic for every policy and every transform stack (transforms must draw from their own
generators, see the house style). Rows are never reset mid-run: a row's statistics are read
from :meth:`~uas_sep_env.core.BatchedAirspace.episode_stats` at the step its episode ends.
"""

from __future__ import annotations

import csv
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import Compose, EnvBase, Transform, TransformedEnv
from torchrl.envs.utils import step_mdp
from tqdm.auto import tqdm

from uas_sep_env.core import ScenarioSource
from uas_sep_env.envs.torchrl_env import UASSepTorchEnv
from uas_sep_env.keys import ACTIVE_KEY, CBF_INFEASIBLE_KEY, CBF_OVERRIDDEN_KEY
from uas_sep_env.scenario import Scenario

__all__ = ["EpisodeRecord", "EvaluationResult", "evaluate", "METRICS"]

logger = logging.getLogger(__name__)

TransformSpec = Transform | Callable[[], Transform]


@dataclass(frozen=True)
class EpisodeRecord:
    """Outcome of one evaluation episode.

    Attributes:
        seed: The traffic seed.
        nmac_count: NMACs (pairs entering < 100 m, once per encounter).
        mean_min_separation_m: Mean over encounters of the pair's minimum separation (NaN if none).
        flights_completed, flights_total: Arrived flights / flights of the episode.
        completed_fraction: ``flights_completed / flights_total``.
        mean_flight_time_s, mean_delay_s: Over completed flights; delay is flight time minus
            the time at cruise speed along the same route.
        mean_delay_fraction: Mean of delay / nominal flight time.
        speed_changes: Non-hold commands applied.
        decisions: Aircraft-decisions taken (active aircraft x steps).
        override_rate: Fraction of decisions a CBF action filter changed (NaN without one).
        infeasible_rate: Fraction of decisions where no action met the CBF constraint (NaN
            without one).
        truncated: The episode hit the time limit before every flight arrived.
        time_s: Episode length.
    """

    seed: int
    nmac_count: int
    mean_min_separation_m: float
    flights_completed: int
    flights_total: int
    completed_fraction: float
    mean_flight_time_s: float
    mean_delay_s: float
    mean_delay_fraction: float
    speed_changes: int
    decisions: int
    override_rate: float
    infeasible_rate: float
    truncated: bool
    time_s: float

    @classmethod
    def from_stats(
        cls,
        seed: int,
        stats: Mapping[str, Any],
        decisions: int,
        overrides: int | None = None,
        infeasible: int | None = None,
        truncated: bool = False,
    ) -> EpisodeRecord:
        """The record of one finished episode.

        Args:
            seed: The episode's traffic seed.
            stats: One row of :meth:`~uas_sep_env.core.BatchedAirspace.episode_stats`
                (numbers or 0-d tensors) read at the step the episode ended.
            decisions: Active-aircraft decisions of the episode.
            overrides, infeasible: CBF override / infeasible decision counts (``None``
                without an action filter: the rates are then NaN).
            truncated: The episode hit the time limit.
        """
        total = int(stats["flights_total"])
        completed = int(stats["flights_completed"])
        return cls(
            seed=int(seed),
            nmac_count=int(stats["nmac_count"]),
            mean_min_separation_m=float(stats["mean_min_separation_m"]),
            flights_completed=completed,
            flights_total=total,
            completed_fraction=completed / total,
            mean_flight_time_s=float(stats["mean_flight_time_s"]),
            mean_delay_s=float(stats["mean_delay_s"]),
            mean_delay_fraction=float(stats["mean_delay_fraction"]),
            speed_changes=int(stats["speed_changes"]),
            decisions=int(decisions),
            override_rate=overrides / max(decisions, 1) if overrides is not None else math.nan,
            infeasible_rate=infeasible / max(decisions, 1) if infeasible is not None else math.nan,
            truncated=bool(truncated),
            time_s=float(stats["time_s"]),
        )


METRICS: tuple[str, ...] = (
    "nmac_count",
    "mean_min_separation_m",
    "completed_fraction",
    "mean_flight_time_s",
    "mean_delay_s",
    "mean_delay_fraction",
    "speed_changes",
    "override_rate",
    "infeasible_rate",
)
"""Per-episode metrics summarised (mean and standard error) by :class:`EvaluationResult`."""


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

    def to_csv(self, path: str | Path) -> None:
        """Write the per-episode records as CSV."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        names = [f.name for f in fields(EpisodeRecord)]
        with path.open("w", newline="") as fh:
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


def _flag(td: TensorDictBase, key: tuple[str, ...], shape: torch.Size) -> torch.Tensor | None:
    value = td.get(key, None)
    if value is None:
        return None
    return value.reshape(shape).bool()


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
            observation or CBF action filter). Transforms with a ``set_seed`` method are
            reseeded per round from the round's first episode seed. A CBF filter's
            ``("next", "agents", "cbf_overridden")`` / ``("next", "agents", "cbf_infeasible")``
            reports are aggregated over active-aircraft decisions when present.
        num_envs: Rows stepped together (default ``min(episodes, 50)``).
        scenario: Evaluation scenario (default: the fixed default scenario).
        sensing_range_m, num_intruders, device: As for the env.
        progress: Show a tqdm bar over environment steps.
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
    bar = tqdm(
        total=episodes, desc=f"evaluate {label}", unit="ep", disable=not progress, leave=False
    )
    for r in range(rounds):
        rows = min(num_envs, episodes - r * num_envs)
        base = UASSepTorchEnv(
            num_envs=rows,
            scenario=scenario,
            sensing_range_m=sensing_range_m,
            num_intruders=num_intruders,
            device=device,
        )
        env: EnvBase = base
        round_seed = seed + r * num_envs
        if transforms:
            built = [_build_transform(t) for t in transforms]
            # Transforms with their own generator are reseeded from the round's seed so a
            # rerun draws the same perturbations (TorchRL's set_seed only seeds the base env).
            for t in built:
                if callable(getattr(t, "set_seed", None)):
                    t.set_seed(round_seed)
            env = TransformedEnv(base, Compose(*built))
        env.set_seed(round_seed)
        records.extend(_run_round(env, base, act, round_seed, bar))
    bar.close()
    return EvaluationResult(policy=label, episodes=tuple(records))


def _run_round(
    env: EnvBase,
    base: UASSepTorchEnv,
    act: Callable[[TensorDictBase], TensorDictBase],
    first_seed: int,
    bar: Any,
) -> list[EpisodeRecord]:
    b, n = base.batch_size[0], base.n_flights
    shape = torch.Size([b, n])
    td = env.reset()
    finished = torch.zeros(b, dtype=torch.bool)
    decisions = torch.zeros(b, dtype=torch.long)
    overrides = torch.zeros(b, dtype=torch.long)
    infeasible = torch.zeros(b, dtype=torch.long)
    has_cbf = False
    stats: dict[str, list[Any]] = {}
    truncated = torch.zeros(b, dtype=torch.bool)
    with torch.no_grad():
        while not bool(finished.all()):
            active = td.get(ACTIVE_KEY).reshape(shape).cpu()
            td = act(td)
            td = env.step(td)
            running = ~finished
            decisions += torch.where(running, active.sum(-1), 0)
            # Decision-time CBF reports describe the action just applied and live in "next"
            # (TorchRL then carries them to the next root, where they are one step stale).
            for source in (td.get("next"), td):
                over = _flag(source, CBF_OVERRIDDEN_KEY, shape)
                infe = _flag(source, CBF_INFEASIBLE_KEY, shape)
                if over is not None or infe is not None:
                    has_cbf = True
                    if over is not None:
                        overrides += torch.where(running, (over.cpu() & active).sum(-1), 0)
                    if infe is not None:
                        infeasible += torch.where(running, (infe.cpu() & active).sum(-1), 0)
                    break
            done = td.get(("next", "done")).reshape(b).cpu()
            newly = done & running
            if bool(newly.any()):
                current = base.airspace.episode_stats()
                for key, value in current.items():
                    stats.setdefault(key, [None] * b)
                    for i in torch.nonzero(newly).flatten().tolist():
                        stats[key][i] = value[i].item()
                trunc = td.get(("next", "truncated")).reshape(b).cpu()
                truncated |= newly & trunc
                finished |= newly
                bar.update(int(newly.sum()))
            td = step_mdp(td, keep_other=True)
    return [
        EpisodeRecord.from_stats(
            first_seed + i,
            {key: values[i] for key, values in stats.items()},
            int(decisions[i]),
            int(overrides[i]) if has_cbf else None,
            int(infeasible[i]) if has_cbf else None,
            bool(truncated[i]),
        )
        for i in range(b)
    ]
