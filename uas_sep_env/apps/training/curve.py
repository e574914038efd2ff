"""The training curve: screen NMAC/episode, throughput and training reward against wall time,
drawn from one run's ``metrics.csv`` or from several stages of a lineage end to end."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["plot_training_curve"]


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


@dataclass
class _Curves:
    """The points of the three panels, against wall time (min) over the stages end to end."""

    series: dict[str, list[tuple[float, float, float]]] = field(default_factory=dict)
    delay: list[tuple[float, float]] = field(default_factory=list)
    undone: list[tuple[float, float]] = field(default_factory=list)
    reward: list[tuple[float, float]] = field(default_factory=list)
    degradation: list[tuple[float, float]] = field(default_factory=list)
    boundaries: list[float] = field(default_factory=list)
    total_frames: int = 0


def _collect(stages: list[list[dict[str, str]]]) -> _Curves:
    """Screen NMAC (with SE) per condition, delay, completion, reward and training R."""
    c, offset = _Curves(), 0.0
    for rows in stages:
        for r in rows:
            t = offset + float(r["wall_time_s"]) / 60
            c.reward.append((t, float(r["reward_per_aircraft_step"])))
            c.degradation.append((t, _value(r, "degradation_r")))
            if r.get("eval_nmac_per_episode", "") == "":
                continue
            c.series.setdefault("nominal", []).append(
                (t, _value(r, "eval_nmac_per_episode"), _value(r, "eval_nmac_se")))
            c.delay.append((t, 100 * _value(r, "eval_delay_fraction")))
            c.undone.append((t, 100 * (1 - _value(r, "eval_completed_fraction"))))
            for key in r:
                if key.startswith("eval_R") and key.endswith("_nmac_per_episode") and r[key] != "":
                    name = key[len("eval_"): -len("_nmac_per_episode")]
                    c.series.setdefault(name, []).append((t, float(r[key]), _value(r, f"eval_{name}_nmac_se")))
        if rows:
            offset += float(rows[-1]["wall_time_s"]) / 60
            c.total_frames += int(rows[-1]["frames"])
        c.boundaries.append(offset)
    return c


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
    c = _collect(stages)
    series, delay, undone, reward, degradation = c.series, c.delay, c.undone, c.reward, c.degradation
    boundaries, total_frames = c.boundaries, c.total_frames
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
