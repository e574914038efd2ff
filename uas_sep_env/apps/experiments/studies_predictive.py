"""The ``predictive`` study (issue 15): does an action filter help this policy?

The paper grid's ``R`` axis at 0.2 spacing (0, 0.2, ..., 1; adversarial degradation), the
shipped nominal PPO, 100 paired episodes, every filter at ``R_max = 0.7``:

* no filter; the CBF filter of Algorithm 1 (``"action"``, alpha 5 s, gamma 0.2);
* the predictive filter (``"predictive"``: 30 s horizon, 200 m, best backup,
  least-violating fallback) and the same with the issue's literal fallback to the policy
  (sweep filter ``"predictive_nominal"``);
* its right-of-way variant (``"predictive_row"``);
* the observation filter, and the observation filter with the predictive filter
  (``"observation+predictive"``).

The four new settings are the sweep ``uas_sep_env/apps/experiments/sweeps/predictive.toml``
(``uas-sep study predictive`` runs it into ``results/predictive.jsonl``); the three
baselines are the paper sweep's own episodes (``results/paper.jsonl.gz``: the same policy,
seeds 0-99, stages and runner, so every comparison stays paired by episode). The report
(``predictive.md``, ``fig_predictive.png``) tabulates NMAC/episode with 95 % intervals, the
paired difference against no filter, delay, override and infeasibility rates, and checks the
issue's targets.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from .paper_rows import PAPER_RESULTS, paper_sweep_rows
from .stats import finite_values, mean_ci, nmac_by_episode, paired_difference, paired_ratio
from .study_figures import finish_r_axis_figure

__all__ = ["PREDICTIVE_R", "PREDICTIVE_FILTERS", "SETTINGS", "PREDICTIVE_RESULTS", "predictive_grid",
           "write_predictive_report"]

PREDICTIVE_R: tuple[float, ...] = tuple(round(0.2 * k, 1) for k in range(6))
R_MAX = 0.7
PREDICTIVE_RESULTS = Path("results/predictive.jsonl")

PAPER_BASELINES: dict[str, str] = {"no filter": "none", "CBF (Algorithm 1)": "action", "observation": "observation"}
"""Setting name -> the paper sweep's filter."""

FLOWN: dict[str, str] = {
    "predictive": "predictive",
    "predictive, fallback to policy": "predictive_nominal",
    "predictive, right of way": "predictive_row",
    "observation + predictive": "observation+predictive",
}
"""Setting name -> the predictive sweep's filter."""

SETTINGS = {**PAPER_BASELINES, **FLOWN}

PREDICTIVE_FILTERS: tuple[str, ...] = ("no filter", "CBF (Algorithm 1)", "predictive",
                                       "predictive, fallback to policy", "predictive, right of way",
                                       "observation", "observation + predictive")
"""Every setting of the report, in table order."""


def _selections(names: dict[str, str]) -> dict[str, tuple[str, float | None]]:
    return {name: (f, None if f == "none" else R_MAX) for name, f in names.items()}


def predictive_grid(results: Path = PREDICTIVE_RESULTS, paper_results: Path = PAPER_RESULTS,
                    episodes: int = 100) -> dict[tuple[str, float], list[dict[str, Any]]]:
    """``(setting name, R) -> records``: the baselines from the paper sweep, the rest from the
    predictive sweep (empty lists where a file lacks them)."""
    grid = {**paper_sweep_rows(_selections(PAPER_BASELINES), PREDICTIVE_R, episodes, paper_results),
            **paper_sweep_rows(_selections(FLOWN), PREDICTIVE_R, episodes, results)}
    return {(name, R): grid[(name, R)] for name in PREDICTIVE_FILTERS for R in PREDICTIVE_R}








def paper_baselines(path: Path = PAPER_RESULTS, episodes: int = 100) -> dict[tuple[str, float], list[dict[str, Any]]]:
    """``(setting name, R) -> records`` of the baselines from the paper sweep's results (the
    first ``episodes`` episodes of each; empty lists where the file lacks them)."""
    selections = {name: (sweep_name, None if sweep_name == "none" else R_MAX)
                  for name, sweep_name in PAPER_BASELINES.items()}
    return paper_sweep_rows(selections, PREDICTIVE_R, episodes, path)


def write_predictive_report(results: Path, out_dir: Path, paper_results: Path = PAPER_RESULTS,
                            episodes: int = 100) -> list[Path]:
    """``predictive.md`` (table and target checks) and ``fig_predictive.png`` from the
    predictive sweep's ``results`` and the paper sweep's ``paper_results``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    grid = predictive_grid(results, paper_results, episodes)
    lines = ["| filter | R | NMAC / episode | Δ vs no filter [95 % CI] | mean delay (%) | override rate (%) "
             "| infeasible (%) |", "|---|---:|---:|---:|---:|---:|---:|"]
    for (name, R), records in grid.items():
        if not records:
            lines.append(f"| {name} | {R:g} | (not run) | | | | |")
            continue
        nmac, half = mean_ci(finite_values(records, "nmac_count"))
        base = grid.get(("no filter", R))
        delta = ""
        if name != "no filter" and base:
            d = paired_difference(nmac_by_episode(records), nmac_by_episode(base))
            delta = d.text
        delay, _ = mean_ci(finite_values(records, "mean_delay_fraction"))
        override, _ = mean_ci(finite_values(records, "override_rate"))
        infeasible, _ = mean_ci(finite_values(records, "infeasible_rate"))
        rates = (f"{100 * override:.2f}" if math.isfinite(override) else "",
                 f"{100 * infeasible:.2f}" if math.isfinite(infeasible) else "")
        lines.append(f"| {name} | {R:g} | {nmac:.2f} ± {half:.2f} | {delta} | {100 * delay:.1f} | {rates[0]} "
                     f"| {rates[1]} |")
    table = out_dir / "predictive.md"
    table.write_text(
        f"# Action filters under adversarial GNSS degradation (shipped nominal PPO, R_max = {R_MAX}, "
        f"{episodes} paired episodes)\n\n"
        "± is the half-width of the 95 % Student-t interval; Δ is paired by episode against no filter at the same R; "
        "delay is the mean per-flight delay as a share of the nominal flight time. No filter, CBF (Algorithm 1) "
        "and observation are the paper sweep's episodes (results/paper.jsonl.gz, same seeds).\n\n"
        + "\n".join(lines) + "\n\n## Targets (issue 15)\n\n" + "\n".join(_targets(grid)) + "\n")
    figure = out_dir / "fig_predictive.png"
    _figure(grid, figure)
    return [table, figure]


def _targets(grid: dict[tuple[str, float], list[dict[str, Any]]]) -> list[str]:
    """The issue's targets, each judged on its paired 95 % interval, never on a point
    estimate: at R = 0 the interval of (filter - no filter) must end at or below +0.10
    NMAC/episode; at R = 1 the interval of the share of unfiltered NMACs the filter leaves
    (paired ratio, delta method) must end at or below 20 %; observation + predictive is
    worse than observation alone at an R where their paired interval lies above 0."""
    out = []
    for name in ("predictive", "predictive, fallback to policy", "predictive, right of way"):
        cells = [grid.get((n, R)) for n, R in ((name, 0.0), ("no filter", 0.0), (name, 1.0), ("no filter", 1.0))]
        if not all(cells):
            continue
        at0 = paired_difference(nmac_by_episode(cells[0]), nmac_by_episode(cells[1]))
        at1 = paired_ratio(nmac_by_episode(cells[2]), nmac_by_episode(cells[3]))
        out.append(f"- **{name}**: R = 0 {at0.mean_a:.2f} vs {at0.mean_b:.2f} unfiltered, paired difference "
                   f"{at0.text} (target: interval at most +0.10; {'met' if at0.high <= 0.1 + 1e-12 else 'missed'}); "
                   f"R = 1 {at1.mean_a:.2f} = {100 * at1.ratio:.0f} % [{100 * at1.low:.0f}, {100 * at1.high:.0f}] "
                   f"of {at1.mean_b:.2f} unfiltered (target: interval at most 20 %; "
                   f"{'met' if at1.high <= 0.2 + 1e-12 else 'missed'})")
    diffs, worse = [], []
    for R in PREDICTIVE_R:
        a, b = grid.get(("observation + predictive", R)), grid.get(("observation", R))
        if a and b:
            d = paired_difference(nmac_by_episode(a), nmac_by_episode(b))
            diffs.append(f"R = {R:g}: {d.text}")
            if d.low > 1e-12:
                worse.append(R)
    if diffs:
        out.append("- **observation + predictive not significantly worse than observation alone at any R**: "
                   + ("met" if not worse else f"missed at R = {', '.join(f'{r:g}' for r in worse)}"))
        out.append("  (paired difference, observation + predictive minus observation, NMAC/episode [95 % CI]: "
                   + "; ".join(diffs) + ")")
    return out


def _figure(grid: dict[tuple[str, float], list[dict[str, Any]]], path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13, 4.5), dpi=100)
    FigureCanvasAgg(fig)
    nmac_ax, delay_ax, override_ax = fig.subplots(1, 3)
    colours = dict(zip(PREDICTIVE_FILTERS, ("black", "tab:orange", "tab:green", "tab:red", "tab:purple",
                                            "tab:brown", "tab:pink"), strict=True))
    for name in PREDICTIVE_FILTERS:
        rs = [R for R in PREDICTIVE_R if grid.get((name, R))]
        if not rs:
            continue
        nmac = [mean_ci(finite_values(grid[(name, R)], "nmac_count")) for R in rs]
        nmac_ax.errorbar(rs, [m for m, _ in nmac], yerr=[h for _, h in nmac], marker="o", ms=3, capsize=2,
                         label=name, color=colours[name])
        delay_ax.plot(rs, [100 * mean_ci(finite_values(grid[(name, R)], "mean_delay_fraction"))[0] for R in rs],
                      marker="o", ms=3, label=name, color=colours[name])
        if name != "no filter" and "observation" != name:
            override_ax.plot(rs, [100 * mean_ci(finite_values(grid[(name, R)], "override_rate"))[0] for R in rs],
                             marker="o", ms=3, label=name, color=colours[name])
    nmac_ax.set_yscale("symlog", linthresh=0.1)
    finish_r_axis_figure(fig, ((nmac_ax, "NMAC / episode (95 % CI)"),
                               (delay_ax, "mean delay (% of nominal time)"),
                               (override_ax, "action-filter override rate (%)")),
                         f"Action filters on the shipped nominal PPO (R_max = {R_MAX})", path)
