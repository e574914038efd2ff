"""The ``robust`` study (issue 12): are training-time robustness and the observation filter
complementary, redundant or in conflict?

{nominal PPO, robust PPO} x {no filter, observation filter R_max 0.4 and 0.7, CBF filter
R_max 0.7} x the paper's adversary at R = 0, 0.1, ..., 1, 100 paired episodes (seeds 0-99).
The robust policy's settings are the sweep ``uas_sep_env/apps/experiments/sweeps/robust.toml``
(``uas-sep study robust`` runs it into ``results/robust.jsonl``; it also flies the CBF filter
at R_max 0.4); the nominal policy's are the paper sweep's own episodes (:mod:`.paper_rows`),
paired by seed.

The verdict at each R compares the combination (robust + filter) with the better of the two
single measures (robust alone, nominal + filter), paired by episode: **complementary** when
the combination is lower with 95 % confidence, **in conflict** when it is higher, otherwise
**redundant** (no difference detectable on 100 episodes).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from .paper_rows import PAPER_RESULTS, paper_sweep_rows
from .stats import PairedDifference, by_episode, estimate, mean_ci, paired_difference
from .study_figures import finish_r_axis_figure

__all__ = ["ROBUST_R", "ROBUST_FILTERS", "ROBUST_RESULTS", "robust_grid", "write_robust_report", "verdict"]

ROBUST_R: tuple[float, ...] = tuple(round(0.1 * k, 1) for k in range(11))
ROBUST_RESULTS = Path("results/robust.jsonl")

ROBUST_FILTERS: dict[str, tuple[str, float | None]] = {
    "no filter": ("none", None),
    "observation, R_max 0.4": ("observation", 0.4),
    "observation, R_max 0.7": ("observation", 0.7),
    "CBF, R_max 0.7": ("action", 0.7),
}
"""Filter setting name -> (sweep filter, R_max)."""

POLICIES = ("nominal PPO", "robust PPO")


def verdict(combined: dict[int, float], robust: dict[int, float],
            filtered: dict[int, float]) -> tuple[str, PairedDifference]:
    """``(verdict, combination - better single measure)``, paired by episode."""
    best = robust if estimate(robust.values()).mean <= estimate(filtered.values()).mean else filtered
    d = paired_difference(combined, best)
    if not math.isfinite(d.high) or (d.low <= 0.0 <= d.high):
        return "redundant", d
    return ("complementary" if d.high < 0.0 else "in conflict"), d




def robust_grid(results: Path = ROBUST_RESULTS, paper_results: Path = PAPER_RESULTS,
                episodes: int = 100) -> dict[tuple[str, str, float], list[dict[str, Any]]]:
    """``(policy, filter setting, R) -> records``: the nominal PPO from the paper sweep, the
    robust PPO from the robust sweep."""
    grid = {}
    for policy, path in zip(POLICIES, (paper_results, results), strict=True):
        for (name, R), records in paper_sweep_rows(ROBUST_FILTERS, ROBUST_R, episodes, path).items():
            grid[(policy, name, R)] = records
    return grid


def write_robust_report(results: Path, out_dir: Path, paper_results: Path = PAPER_RESULTS,
                        episodes: int = 100) -> list[Path]:
    """``robust.md`` (NMAC/episode of every setting, the verdict per filter and R, the cost
    at R = 0) and ``fig_robust.png`` from the robust sweep's ``results`` and the paper
    sweep's ``paper_results``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    grid = robust_grid(results, paper_results, episodes)

    def cell(policy: str, name: str, R: float, metric: str = "nmac_count", scale: float = 1.0) -> str:
        records = grid.get((policy, name, R), [])
        if not records:
            return "(not run)"
        m, h = mean_ci([scale * float(r[metric]) for r in records])
        return f"{m:.2f} ± {h:.2f}"

    head = " | ".join(f"{p}, {n}" for p in POLICIES for n in ROBUST_FILTERS)
    lines = [f"| R | {head} |", "|---:|" + "---:|" * (len(POLICIES) * len(ROBUST_FILTERS))]
    for R in ROBUST_R:
        lines.append(f"| {R:g} | " + " | ".join(cell(p, n, R) for p in POLICIES for n in ROBUST_FILTERS) + " |")
    verdicts = ["| filter | R | robust + filter | robust alone | nominal + filter | combination − better single "
                "[95 % CI] | verdict |", "|---|---:|---:|---:|---:|---:|---|"]
    for name in list(ROBUST_FILTERS)[1:]:
        for R in ROBUST_R:
            parts = [grid.get(key, []) for key in (("robust PPO", name, R), ("robust PPO", "no filter", R),
                                                    ("nominal PPO", name, R))]
            if not all(parts):
                continue
            maps = [by_episode(p, "nmac_count") for p in parts]
            word, d = verdict(*maps)
            verdicts.append(f"| {name} | {R:g} | {cell('robust PPO', name, R)} "
                            f"| {cell('robust PPO', 'no filter', R)} | {cell('nominal PPO', name, R)} "
                            f"| {d.text} | {word} |")
    cost = ["| policy | filter | NMAC / episode at R = 0 | mean delay at R = 0 (%) | mean min separation (m) |",
            "|---|---|---:|---:|---:|"]
    for policy in POLICIES:
        for name in ROBUST_FILTERS:
            if grid.get((policy, name, 0.0)):
                cost.append(f"| {policy} | {name} | {cell(policy, name, 0.0)} | "
                            f"{cell(policy, name, 0.0, 'mean_delay_fraction', 100.0)} | "
                            f"{cell(policy, name, 0.0, 'mean_min_separation_m')} |")
    table = out_dir / "robust.md"
    table.write_text(
        f"# Robust training and runtime filtering (adversarial degradation, {episodes} paired episodes)\n\n"
        "NMAC / episode, mean ± half-width of the 95 % Student-t interval. Nominal PPO rows are the paper "
        "sweep's episodes (results/paper.jsonl.gz, same seeds); filters use alpha 5 s, gamma 0.2, the paper's "
        "solver.\n\n" + "\n".join(lines)
        + "\n\n## Complementary, redundant or in conflict?\n\nThe combination against the better of robust "
        "alone and nominal + filter, paired by episode: complementary if lower with 95 % confidence, in conflict "
        "if higher, redundant otherwise.\n\n" + "\n".join(verdicts)
        + "\n\n## The cost at R = 0\n\n" + "\n".join(cost) + "\n")
    figure = out_dir / "fig_robust.png"
    _figure(grid, figure)
    return [table, figure]


def _figure(grid: dict[tuple[str, str, float], list[dict[str, Any]]], path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.5), dpi=100)
    FigureCanvasAgg(fig)
    nmac_ax, delay_ax = fig.subplots(1, 2)
    colours = dict(zip(ROBUST_FILTERS, ("black", "tab:blue", "tab:green", "tab:orange"), strict=True))
    for policy, style in zip(POLICIES, ("--", "-"), strict=True):
        for name in ROBUST_FILTERS:
            rs = [R for R in ROBUST_R if grid.get((policy, name, R))]
            if not rs:
                continue
            nmac = [mean_ci([float(r["nmac_count"]) for r in grid[(policy, name, R)]]) for R in rs]
            nmac_ax.errorbar(rs, [m for m, _ in nmac], yerr=[h for _, h in nmac], ls=style, marker="o", ms=3,
                             capsize=2, color=colours[name], label=f"{policy}, {name}")
            delay_ax.plot(rs, [100 * mean_ci([float(r["mean_delay_fraction"]) for r in grid[(policy, name, R)]])[0]
                               for R in rs], ls=style, marker="o", ms=3, color=colours[name])
    nmac_ax.set_yscale("symlog", linthresh=0.1)
    finish_r_axis_figure(fig, ((nmac_ax, "NMAC / episode (95 % CI)"),
                               (delay_ax, "mean delay (% of nominal time)")),
                         "Nominal (dashed) vs robust (solid) PPO, with and without runtime filters", path)
