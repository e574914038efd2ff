"""The ``saferl`` study (issue 16): runtime filtering vs constrained RL vs robust training.

The paper's ``R`` axis (0, 0.25, 0.5, 0.75, 1; adversarial degradation), 100 paired
episodes, five architectures a safety engineer could field:

* ``ppo`` -- the shipped nominal PPO, unfiltered;
* ``ppo + observation filter`` -- the same behind the observation filter (``R_max = 0.7``);
* ``ppo-lagrangian`` -- the shipped PPO-Lagrangian checkpoint (``uas-sep train --cost-limit``;
  docs/safe_rl.md), unfiltered, and ``ppo-lagrangian + observation filter``;
* ``ppo-robust`` -- the shipped PPO fine-tuned under R-contamination, unfiltered.

The study flies the three settings of the shipped PPO-Lagrangian and robust PPO; the nominal
PPO's two settings are the paper sweep's own episodes (``results/paper.jsonl.gz``, same
seeds and conditions; under the default cost an episode's cost is its NMAC count). Nominal
is the adversary at ``R = 0`` (the identity, tested), so a setting's five intensities share
one batch. The report (``saferl.md``, ``fig_saferl.png``) tabulates NMAC/episode with 95 % intervals,
the paired difference against the unfiltered nominal PPO at the same ``R``, the episode's
safety cost (:mod:`uas_sep_env.cost`; the NMAC count under the default cost) with its 95 %
interval, and the mean delay.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from uas_sep_env.stages.stack import NO_FILTER, StageStack

from .stats import finite_values, mean_ci, nmac_by_episode, paired_difference
from .study import Study, StudyConfig
from .study_figures import finish_r_axis_figure

__all__ = ["SAFERL_R", "SAFERL_SETTINGS", "saferl_study", "write_saferl_report"]

SAFERL_R: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0)
R_MAX = 0.7
BASELINE = "ppo"

SAFERL_SETTINGS: dict[str, tuple[str, str]] = {
    "ppo": ("ppo", NO_FILTER),
    "ppo + observation filter": ("ppo", "observation"),
    "ppo-lagrangian": ("ppo-lagrangian", NO_FILTER),
    "ppo-lagrangian + observation filter": ("ppo-lagrangian", "observation"),
    "ppo-robust": ("ppo-robust", NO_FILTER),
}
"""Setting name -> (registered policy, filter)."""


PAPER_SETTINGS: dict[str, str] = {"ppo": "none", "ppo + observation filter": "observation"}
"""Settings read from the paper sweep (name -> its filter)."""


def saferl_study() -> Study:
    """R axis x the settings above not in the paper sweep, 100 paired episodes."""
    configs = []
    for name, (policy, filter_name) in SAFERL_SETTINGS.items():
        if name in PAPER_SETTINGS:
            continue
        for R in SAFERL_R:
            stack = StageStack(threat="adversarial", R=R, filter=filter_name, R_max=R_MAX)
            configs.append(StudyConfig(f"{name}, R={R:g}", policy, stack, None, {"setting": name, "R": R}))
    return Study("saferl", tuple(configs))








def _grid(study: Study, results: dict[str, list[dict[str, Any]]]) -> dict[tuple[str, float], list[dict[str, Any]]]:
    from .paper_rows import PAPER_RESULTS, paper_sweep_rows

    paper = paper_sweep_rows({n: (f, None if f == "none" else R_MAX) for n, f in PAPER_SETTINGS.items()},
                             SAFERL_R, study.episodes, PAPER_RESULTS)
    paper = {key: [{**r, "episode_cost": r.get("episode_cost", float(r["nmac_count"]))} for r in records]
             for key, records in paper.items()}
    flown = {(c.tags["setting"], float(c.tags["R"])): results.get(c.label, []) for c in study.configs}
    merged = {**paper, **flown}
    return {(name, R): merged.get((name, R), []) for name in SAFERL_SETTINGS for R in SAFERL_R}


def write_saferl_report(study: Study, results: dict[str, list[dict[str, Any]]], out_dir: Path) -> list[Path]:
    """``saferl.md`` (the table) and ``fig_saferl.png``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    grid = _grid(study, results)
    lines = ["| setting | R | NMAC / episode | Δ vs ppo [95 % CI] | episode cost | mean delay (%) |",
             "|---|---:|---:|---:|---:|---:|"]
    for (name, R), records in grid.items():
        if not records:
            lines.append(f"| {name} | {R:g} | (not run) | | | |")
            continue
        nmac, half = mean_ci(finite_values(records, "nmac_count"))
        cost, cost_half = mean_ci(finite_values(records, "episode_cost"))
        base = grid.get((BASELINE, R))
        delta = ""
        if name != BASELINE and base:
            d = paired_difference(nmac_by_episode(records), nmac_by_episode(base))
            delta = d.text
        delay, _ = mean_ci(finite_values(records, "mean_delay_fraction"))
        lines.append(f"| {name} | {R:g} | {nmac:.2f} ± {half:.2f} | {delta} | {cost:.2f} ± {cost_half:.2f} "
                     f"| {100 * delay:.1f} |")
    table = out_dir / "saferl.md"
    table.write_text(
        f"# Runtime filter vs constrained RL vs robust training under adversarial GNSS degradation "
        f"({study.episodes} paired episodes, observation filter at R_max = {R_MAX})\n\n"
        "± is the half-width of the 95 % Student-t interval; Δ is paired by episode against the unfiltered "
        "nominal PPO at the same R; the episode cost is the team safety cost of uas_sep_env.cost (the NMAC "
        "count under the default NMACCost); delay is the mean per-flight delay as a share of the nominal "
        "flight time.\n\n" + "\n".join(lines) + "\n")
    figure = out_dir / "fig_saferl.png"
    _figure(grid, figure)
    return [table, figure]


def _figure(grid: dict[tuple[str, float], list[dict[str, Any]]], path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13, 4.5), dpi=100)
    FigureCanvasAgg(fig)
    nmac_ax, cost_ax, delay_ax = fig.subplots(1, 3)
    for name in SAFERL_SETTINGS:
        rs = [R for R in SAFERL_R if grid.get((name, R))]
        if not rs:
            continue
        style = {"ls": "--" if "filter" in name else "-", "marker": "o", "ms": 3}
        nmac = [mean_ci(finite_values(grid[(name, R)], "nmac_count")) for R in rs]
        nmac_ax.errorbar(rs, [m for m, _ in nmac], yerr=[h for _, h in nmac], capsize=2, label=name, **style)
        cost = [mean_ci(finite_values(grid[(name, R)], "episode_cost")) for R in rs]
        cost_ax.errorbar(rs, [m for m, _ in cost], yerr=[h for _, h in cost], capsize=2, label=name, **style)
        delay_ax.plot(rs, [100 * mean_ci(finite_values(grid[(name, R)], "mean_delay_fraction"))[0] for R in rs],
                      label=name, **style)
    for ax in (nmac_ax, cost_ax):
        ax.set_yscale("symlog", linthresh=0.1)
    finish_r_axis_figure(fig, ((nmac_ax, "NMAC / episode (95 % CI)"),
                               (cost_ax, "episode safety cost (95 % CI)"),
                               (delay_ax, "mean delay (% of nominal time)")),
                         f"Runtime filter (R_max = {R_MAX}) vs PPO-Lagrangian vs robust PPO", path)
