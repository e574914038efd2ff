"""The ``threats`` study (issue 11): which filter helps against which GNSS threat?

The shipped nominal PPO (``"ppo"``) on the ``urban_canyons`` scenario (the default routes
with degradation zones at the crossings and merges), 100 paired episodes per setting, under
each per-aircraft threat model at three intensities ``R`` (0.3, 0.6, 1; every model's
declared bound is ``R kappa``), with

* no filter; the observation filter (``"observation"``, ``R_max`` 0.7); the CBF action
  filter of Algorithm 1 (``"action"``, ``R_max`` 0.7) -- both with the paper's set
  (heading exact);
* the predictive action filter (``"predictive"``, ``R_max`` 0.7, its defaults: 30 s, 200 m,
  best backup, least-violating fallback) and the certified filter (``"certified"``,
  ``R_max`` 1.0 -- the bound the theorem of docs/filters.md needs at ``R`` = 1 --, 30 s,
  100 m, constant-velocity intruders, largest-lower-bound fallback); issue 28;
* against the heading attack also the observation, CBF and predictive filters with heading
  uncertainty in their set (``kappa_psi`` = the attack's 0.35 rad), to separate "the filter is
  blind to heading" from "the filter cannot help" (the certified filter assumes exact
  headings and has no such variant);
* the nominal baseline (no threat) with each filter.

The report (``threats.md``, ``fig_threats.png``) tabulates NMAC/episode with 95 % Student-t
intervals and the paired difference against no filter under the same threat, the mean
minimum separation and the mean delay.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from uas_sep_env.bounds import PAPER_BOUNDS, GNSSBounds
from uas_sep_env.stages.stack import NO_FILTER, StageStack

from .stats import finite_values, mean_ci, nmac_by_episode, paired_difference
from .study import Study, StudyConfig

__all__ = ["THREAT_R", "THREAT_MODELS", "THREAT_FILTERS", "FILTER_R_MAX", "HEADING_KAPPA_RAD", "threats_study",
           "write_threats_report"]

THREAT_R: tuple[float, ...] = (0.3, 0.6, 1.0)
"""Intensities (every model's bound is ``R kappa``)."""
R_MAX = 0.7
HEADING_KAPPA_RAD = 0.35
"""The heading attack's ``kappa_psi`` (20 degrees)."""
SCENARIO = "urban_canyons"

THREAT_MODELS: dict[str, tuple[str, dict[str, Any]]] = {
    "Gauss-Markov bias": ("gauss_markov", {"sigma_m": 30.0, "tau_s": 60.0, "sigma_speed_mps": 1.0}),
    "dropout (hold)": ("dropout", {"rate_per_s": 1.0 / 120.0, "zone_rate_per_s": 0.2, "outage_s": 20.0,
                                   "mode": "hold"}),
    "spoofing": ("spoofing", {"fraction": 0.25, "rate_mps": 1.0}),
    "heading attack": ("heading", {"kappa_heading_rad": HEADING_KAPPA_RAD, "mode": "hide_danger"}),
    "policy-gradient (PGD)": ("policy_gradient", {"policy": "ppo", "method": "pgd", "steps": 3}),
}
"""Setting name -> (registered threat model, its parameters)."""

THREAT_FILTERS: dict[str, tuple[str, GNSSBounds]] = {
    "no filter": (NO_FILTER, PAPER_BOUNDS),
    "observation": ("observation", PAPER_BOUNDS),
    "CBF": ("action", PAPER_BOUNDS),
    "predictive": ("predictive", PAPER_BOUNDS),
    "certified": ("certified", PAPER_BOUNDS),
}
HEADING_AWARE_FILTERS: dict[str, tuple[str, GNSSBounds]] = {
    "observation, heading-aware": ("observation", GNSSBounds(kappa_heading_rad=HEADING_KAPPA_RAD)),
    "CBF, heading-aware": ("action", GNSSBounds(kappa_heading_rad=HEADING_KAPPA_RAD)),
    "predictive, heading-aware": ("predictive", GNSSBounds(kappa_heading_rad=HEADING_KAPPA_RAD)),
}
FILTER_R_MAX: dict[str, float] = {"certified": 1.0}
"""Filters flown at another ``R_max`` than :data:`R_MAX` (the certified filter at the bound
its guarantee needs for every ``R`` of the study)."""


def _config(threat: str, R: float, filter_label: str, filter_name: str, bounds: GNSSBounds,
            model: str | None, params: dict[str, Any]) -> StudyConfig:
    stack = StageStack(threat=model, R=R if model else 0.0, filter=filter_name,
                       R_max=FILTER_R_MAX.get(filter_name, R_MAX), bounds=bounds, threat_params=dict(params))
    return StudyConfig(f"{threat}, R={R:g}, {filter_label}", "ppo", stack, SCENARIO,
                       {"threat_model": threat, "R": R, "filter": filter_label})


def threats_study() -> Study:
    """(nominal + threat models x R) x filters, the shipped PPO, 100 paired episodes."""
    configs = [_config("nominal", 0.0, label, name, bounds, None, {})
               for label, (name, bounds) in THREAT_FILTERS.items()]
    for threat, (model, params) in THREAT_MODELS.items():
        filters = dict(THREAT_FILTERS)
        if model == "heading":
            filters.update(HEADING_AWARE_FILTERS)
        for R in THREAT_R:
            for label, (name, bounds) in filters.items():
                configs.append(_config(threat, R, label, name, bounds, model, params))
    return Study("threats", tuple(configs))


def _grid(study: Study, results: dict[str, list[dict[str, Any]]]
          ) -> dict[tuple[str, float, str], list[dict[str, Any]]]:
    return {(c.tags["threat_model"], float(c.tags["R"]), c.tags["filter"]): results.get(c.label, [])
            for c in study.configs}


def threats_table(study: Study, results: dict[str, list[dict[str, Any]]]) -> str:
    """The markdown table of the report (also pasted into ``docs/threats.md``)."""
    grid = _grid(study, results)
    lines = ["| threat | R | filter | NMAC / episode | Δ vs no filter [95 % CI] | mean min separation (m) "
             "| mean delay (s) |", "|---|---:|---|---:|---:|---:|---:|"]
    for (threat, R, name), records in grid.items():
        if not records:
            lines.append(f"| {threat} | {R:g} | {name} | (not run) | | | |")
            continue
        nmac, half = mean_ci(finite_values(records, "nmac_count"))
        delta = ""
        base = grid.get((threat, R, "no filter"))
        if name != "no filter" and base:
            d = paired_difference(nmac_by_episode(records), nmac_by_episode(base))
            delta = d.text
        separation, _ = mean_ci(finite_values(records, "mean_min_separation_m"))
        delay, _ = mean_ci(finite_values(records, "mean_delay_s"))
        lines.append(f"| {threat} | {R:g} | {name} | {nmac:.2f} ± {half:.2f} | {delta} | {separation:.0f} "
                     f"| {delay:+.1f} |")
    return "\n".join(lines)


def write_threats_report(study: Study, results: dict[str, list[dict[str, Any]]], out_dir: Path) -> list[Path]:
    """``threats.md`` (the table) and ``fig_threats.png`` (NMAC/episode against R per threat
    model, one line per filter)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    table = out_dir / "threats.md"
    table.write_text(
        f"# GNSS threat models x safety filters (shipped nominal PPO, scenario {SCENARIO}, R_max = {R_MAX}, "
        f"{study.episodes} paired episodes)\n\n"
        "± is the half-width of the 95 % Student-t interval; Δ is paired by episode against no filter under the "
        "same threat and R; separation is the per-episode mean of each flight's minimum separation; delay is the "
        "mean per-flight delay against the nominal flight time.\n\n" + threats_table(study, results) + "\n")
    figure = out_dir / "fig_threats.png"
    _figure(_grid(study, results), figure)
    return [table, figure]


def _figure(grid: dict[tuple[str, float, str], list[dict[str, Any]]], path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    threats = list(THREAT_MODELS)
    fig = Figure(figsize=(4 * len(threats), 4), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(threats), sharey=True)
    filters = [*THREAT_FILTERS, *HEADING_AWARE_FILTERS]
    for ax, threat in zip(axes, threats, strict=True):
        for name in filters:
            xs = [0.0, *THREAT_R]
            points = [(R, mean_ci(finite_values(grid.get((threat if R else "nominal", R, name), []), "nmac_count")))
                      for R in xs]
            points = [(R, m) for R, m in points if math.isfinite(m[0])]
            if len(points) < 2 or (name in HEADING_AWARE_FILTERS and threat != "heading attack"):
                continue
            ax.errorbar([R for R, _ in points], [m for _, (m, _) in points],
                        yerr=[h if math.isfinite(h) else 0.0 for _, (_, h) in points],
                        marker="o", ms=3, capsize=2, label=name)
        ax.set_title(threat)
        ax.set_xlabel("intensity R (bound R kappa)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("NMAC / episode (95 % CI)")
    axes[0].set_yscale("symlog", linthresh=0.1)
    axes[threats.index("heading attack")].legend(fontsize=7)  # the panel that holds every filter
    fig.suptitle(f"GNSS threat models x filters, shipped PPO, {SCENARIO} (R_max = {R_MAX})")
    fig.tight_layout()
    fig.savefig(path)
