"""The leaderboard protocol: one policy, a fixed grid of threats and filters, paired seeds.

``uas-sep benchmark POLICY`` flies the policy on the same seeded episodes (episode ``k``
flies the traffic of seed ``seed + k``) under every condition of :class:`Protocol` --
nominal observations and the paper's adversary at ``R`` in {0.25, 0.5, 0.75, 1.0}, each with
no filter, the observation filter, the CBF action filter and the predictive action filter at
``R_max = 0.7``, and the certified filter at ``R_max = 1`` (the bound its guarantee needs at
``R = 1``; docs/filters.md) -- and
summarises it as one leaderboard row (NMAC/episode with 95 % confidence intervals over
episodes, mean minimum separation, completion, delay) plus a JSON of every condition. The
degraded columns average each episode over the four degraded intensities first, so their
intervals are over paired episodes.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from uas_sep_env.apps.evaluation.stats import estimate, mean_over, student_t_quantile
from uas_sep_env.files import json_safe
from uas_sep_env.stages.stack import NO_FILTER, StageStack

from .evaluate import EvaluationResult

__all__ = ["Protocol", "BenchmarkResult", "run_benchmark", "benchmark_from_sweep", "LEADERBOARD_COLUMNS",
           "markdown_rows", "rows_from_json"]

METRICS = ("nmac_count", "mean_min_separation_m", "completed_fraction", "mean_delay_fraction",
           "episode_cost", "override_rate", "infeasible_rate")


@dataclass(frozen=True)
class Protocol:
    """The benchmark grid.

    Attributes:
        R_levels: Degradation intensities; ``0`` is nominal (no threat).
        filters: Filter names (``"none"`` first).
        R_max: The filters' assumed bound.
        filter_R_max: ``(filter, R_max)`` pairs for filters flown at another bound.
        threat: The threat model at ``R > 0``.
        episodes: Paired episodes per condition (100; ``--quick``: 10).
        seed: Episode ``k`` flies the traffic of seed ``seed + k``.
    """

    R_levels: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0)
    filters: tuple[str, ...] = (NO_FILTER, "observation", "action", "predictive", "certified")
    R_max: float = 0.7
    threat: str = "adversarial"
    episodes: int = 100
    seed: int = 0
    filter_R_max: tuple[tuple[str, float], ...] = (("certified", 1.0),)

    def stack(self, R: float, filter_name: str) -> StageStack:
        """The condition of one ``(R, filter)``."""
        return StageStack(threat=None if R == 0 else self.threat, R=R, filter=filter_name,
                          R_max=dict(self.filter_R_max).get(filter_name, self.R_max))

    def conditions(self) -> list[StageStack]:
        """Every (R, filter) setting, R-major."""
        return [self.stack(r, f) for r in self.R_levels for f in self.filters]


def _ci(values: Sequence[float]) -> dict[str, float]:
    """Mean, SE and a two-sided 95 % Student-t interval over episodes."""
    e = estimate(values)
    half = student_t_quantile(0.975, e.n - 1) * e.se if e.n > 1 else math.nan
    return {"mean": e.mean, "se": e.se, "low": e.mean - half, "high": e.mean + half, "n": e.n}


@dataclass
class BenchmarkResult:
    """Per-condition records of one policy under a :class:`Protocol`.

    Attributes:
        policy: The policy's name.
        protocol: The grid it flew.
        results: ``condition label -> EvaluationResult``.
        wall_s: Wall time of the whole benchmark.
    """

    policy: str
    protocol: Protocol
    results: dict[str, EvaluationResult] = field(default_factory=dict)
    wall_s: float = 0.0

    def _episodes(self, stack: StageStack, metric: str) -> dict[int, float]:
        out = {}
        for e in self.results[stack.label()].episodes:
            value = getattr(e, metric)
            if value is not None and math.isfinite(value):
                out[e.seed] = float(value)
        return out

    def degraded_mean(self, filter_name: str, metric: str = "nmac_count") -> dict[str, float]:
        """The metric averaged per episode over the degraded intensities (``R > 0``) of one
        filter, then over episodes (95 % interval over paired episodes); NaN cells for a
        filter outside the protocol."""
        stacks = [s for s in self.protocol.conditions() if s.filter == filter_name and s.threat is not None]
        if not stacks:
            return _ci([])
        return _ci(list(mean_over([self._episodes(s, metric) for s in stacks]).values()))

    def condition(self, R: float, filter_name: str, metric: str) -> dict[str, float]:
        """The metric of one condition (95 % interval over episodes)."""
        return _ci(list(self._episodes(self.protocol.stack(R, filter_name), metric).values()))

    def row(self) -> dict[str, Any]:
        """The leaderboard row (see :data:`LEADERBOARD_COLUMNS`)."""
        return {
            "policy": self.policy,
            "nominal_nmac": self.condition(0.0, NO_FILTER, "nmac_count"),
            "degraded_nmac": self.degraded_mean(NO_FILTER),
            "degraded_nmac_observation_filter": self.degraded_mean("observation"),
            "degraded_nmac_cbf": self.degraded_mean("action"),
            "degraded_nmac_predictive": self.degraded_mean("predictive"),
            "degraded_nmac_certified": self.degraded_mean("certified"),
            "nominal_min_separation_m": self.condition(0.0, NO_FILTER, "mean_min_separation_m"),
            "nominal_completed": self.condition(0.0, NO_FILTER, "completed_fraction"),
            "nominal_delay": self.condition(0.0, NO_FILTER, "mean_delay_fraction"),
            "episodes": self.protocol.episodes,
        }

    def to_dict(self) -> dict[str, Any]:
        """Plain data: the protocol, the row and every condition's metrics."""
        conditions = {}
        for stack in self.protocol.conditions():
            label = stack.label()
            conditions[label] = {"R": stack.R, "filter": stack.filter,
                                 **{m: _ci(list(self._episodes(stack, m).values())) for m in METRICS}}
        return {"policy": self.policy, "protocol": asdict(self.protocol), "wall_s": self.wall_s,
                "row": self.row(), "conditions": conditions}

    def write_json(self, path: str | Path, overwrite: bool = True) -> Path:
        """Write :meth:`to_dict` as JSON (atomically; an existing file is replaced only with
        ``overwrite``, else ``FileExistsError``); returns the path."""
        from uas_sep_env.files import write_text_atomic

        return write_text_atomic(path, json.dumps(json_safe(self.to_dict()), indent=2, allow_nan=False) + "\n",
                                 "--json", overwrite)


LEADERBOARD_COLUMNS = ("policy", "nominal NMAC/ep", "degraded NMAC/ep (no filter)",
                       "degraded + observation filter", "degraded + CBF filter", "degraded + predictive filter",
                       "degraded + certified filter", "min sep (m)", "completed", "delay", "episodes")
"""Columns of :func:`markdown_rows`; "degraded" = mean over adversarial R in {0.25, 0.5,
0.75, 1.0}; separation, completion and delay are nominal; episodes per condition. Rows
written before a column existed show "-" there."""


def _fmt(cell: dict[str, float] | None, digits: int = 2, scale: float = 1.0, suffix: str = "") -> str:
    if cell is None:
        return "-"
    # JSON files hold NaN as null (an empty column of a row read from a sweep).
    mean, low, high = (math.nan if cell[k] is None else cell[k] * scale for k in ("mean", "low", "high"))
    if not math.isfinite(mean):
        return "-"
    if not math.isfinite(low):
        return f"{mean:.{digits}f}{suffix}"
    return f"{mean:.{digits}f}{suffix} [{low:.{digits}f}, {high:.{digits}f}]"


def markdown_rows(rows: Sequence[dict[str, Any]]) -> str:
    """A Markdown table of leaderboard rows (95 % intervals in brackets)."""
    lines = ["| " + " | ".join(LEADERBOARD_COLUMNS) + " |", "|" + "---|" * len(LEADERBOARD_COLUMNS)]
    for r in rows:
        cells = [str(r["policy"]), _fmt(r["nominal_nmac"]), _fmt(r["degraded_nmac"]),
                 _fmt(r["degraded_nmac_observation_filter"]), _fmt(r["degraded_nmac_cbf"]),
                 _fmt(r.get("degraded_nmac_predictive")), _fmt(r.get("degraded_nmac_certified")),
                 f"{r['nominal_min_separation_m']['mean']:.0f}",
                 f"{100 * r['nominal_completed']['mean']:.1f} %",
                 f"{100 * r['nominal_delay']['mean']:+.1f} %", str(r.get("episodes", ""))]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def run_benchmark(policy: Any, name: str, protocol: Protocol = Protocol(), *, num_envs: int = 400,
                  scenario: Any = None, progress: Callable[[str], None] | None = None) -> BenchmarkResult:
    """Fly ``policy`` under every condition of ``protocol`` (paired seeds).

    Args:
        policy: Any callable on TensorDicts writing ``("agents", "action")``.
        name: Its name on the leaderboard.
        protocol: The grid.
        num_envs: Rows stepped together: the conditions of one filter at the degraded
            intensities share a batch of up to this many rows (records do not depend on it).
        scenario: Scenario (default: the default scenario).
        progress: Receives one line per finished condition.
    """
    from .batched import batch_groups, fly_stacks

    start = time.perf_counter()
    result = BenchmarkResult(name, protocol)
    stacks = protocol.conditions()
    for group in batch_groups(stacks, protocol.episodes, num_envs):
        t0 = time.perf_counter()
        flown = fly_stacks(policy, [stacks[i] for i in group], protocol.episodes, protocol.seed, scenario=scenario)
        for i, records in zip(group, flown, strict=True):
            result.results[stacks[i].label()] = EvaluationResult(policy=name, episodes=records)
            if progress is not None:
                mean, se = result.results[stacks[i].label()].summary()["nmac_count"]
                progress(f"{stacks[i].label():45s} NMAC/episode {mean:7.2f} +/- {se:.2f}  "
                         f"({(time.perf_counter() - t0) / len(group):.0f} s)")
    result.wall_s = time.perf_counter() - start
    return result


_SWEEP_NAMES = {NO_FILTER: "none", "observation": "observation", "action": "action"}


def benchmark_from_sweep(results: str | Path, name: str, protocol: Protocol = Protocol()) -> BenchmarkResult:
    """The protocol's conditions read from a sweep's results file instead of flown (the paper
    sweep flies the shipped PPO under every one of them, on the same seeds, with the
    paper's adversary and the filters at ``R_max`` 0.7, alpha 5 s, gamma 0.2).

    Raises:
        ValueError: the file lacks a condition or some of its episodes, or the protocol uses
            a threat model other than the paper's adversary.
    """
    from dataclasses import fields

    from uas_sep_env.apps.experiments.paper_rows import paper_sweep_rows

    from .records import EpisodeRecord

    if protocol.threat != "adversarial":
        raise ValueError("a sweep's results hold the paper's adversary only; protocol.threat must be 'adversarial'")
    # The paper sweep flies the paper's filters only; the other columns stay empty ("-").
    protocol = replace(protocol, filters=tuple(f for f in protocol.filters if f in _SWEEP_NAMES))
    selections = {f: (_SWEEP_NAMES[f], None if f == NO_FILTER else protocol.R_max) for f in protocol.filters}
    grid = paper_sweep_rows(selections, protocol.R_levels, protocol.episodes, Path(results))
    keys = [f.name for f in fields(EpisodeRecord)]
    result = BenchmarkResult(name, protocol)
    for stack in protocol.conditions():
        records = sorted(grid[(stack.filter, stack.R)], key=lambda r: r["episode"])
        if [r["episode"] for r in records] != list(range(protocol.episodes)):
            raise ValueError(f"{results}: condition {stack.label()!r} lacks episodes (found {len(records)} of "
                             f"{protocol.episodes})")
        result.results[stack.label()] = EvaluationResult(
            policy=name, episodes=tuple(EpisodeRecord(**{k: _field(r, k) for k in keys}) for r in records))
    return result


def _field(record: dict[str, Any], key: str) -> Any:
    # Records written before the cost signal existed: under the default cost (an NMAC costs 1)
    # an episode's cost is its NMAC count.
    if key == "episode_cost" and key not in record:
        return float(record["nmac_count"])
    return record[key]


def rows_from_json(paths: Sequence[str | Path]) -> list[dict[str, Any]]:
    """The leaderboard rows of ``uas-sep benchmark --json`` files, in the given order."""
    rows = []
    for path in paths:
        data = json.loads(Path(path).read_text())
        if not isinstance(data, dict) or "row" not in data:
            raise ValueError(f"{path} is not a uas-sep benchmark result (no 'row')")
        rows.append(data["row"])
    return rows
