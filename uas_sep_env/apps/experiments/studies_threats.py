"""The ``threats`` and ``threats_filters`` studies (issues 11, 28): which filter helps against
which GNSS threat?

Both fly the shipped nominal PPO (``"ppo"``) on the ``urban_canyons`` scenario (the default
routes with degradation zones at the crossings and merges), 100 paired episodes per setting
(seeds 0-99), under each per-aircraft threat model at three intensities ``R`` (0.3, 0.6, 1;
every model's declared bound is ``R kappa``), plus the nominal baseline (no threat), with one
list of filters each:

* ``threats`` (issue 11; :data:`THREAT_FILTERS`): no filter; the observation filter
  (``"observation"``, ``R_max`` 0.7); the CBF action filter of Algorithm 1 (``"action"``,
  ``R_max`` 0.7) -- both with the paper's set (heading exact); against the heading attack
  also both filters with heading uncertainty in their set (``kappa_psi`` = the attack's
  0.35 rad), to separate "the filter is blind to heading" from "the filter cannot help".
* ``threats_filters`` (issue 28; :data:`FILTERS_28`): no filter (the paired reference); the
  predictive action filter (``"predictive"``, ``R_max`` 0.7, its defaults: 30 s, 200 m, best
  backup, least-violating fallback); the certified filter (``"certified"``, ``R_max`` 1.0 --
  the bound its theorem (docs/filters.md) needs at ``R`` = 1 --, 30 s, 100 m,
  constant-velocity intruders, the policy's code when nothing is certified:
  ``fallback="nominal"``, pinned here); against the heading attack also the predictive filter
  with ``kappa_psi`` = 0.35 rad in its set (the certified filter assumes exact headings).
* ``threats_bounds`` (issue 28; :data:`FILTERS_BOUNDS`): the predictive and certified filters
  as in ``threats_filters``, each also with per-aircraft bounds from the broadcast accuracy
  (``aircraft_bounds="accuracy"``), under the Gauss-Markov bias and dropout models (the two
  that broadcast an accuracy) and nominally: does the filters' price follow the actual error?
* ``threats_simplex`` (issue 28; :data:`FILTERS_SIMPLEX`): no filter; the certified filter
  (``R_max`` 1.0, as above) with the predictive filter (``R_max`` 0.7, its defaults) as the
  recovery filter of the aircraft it cannot certify (``fallback="predictive"``): the
  configuration fixed, before this study was run, as the one judged against issue 28's
  target.

A report (``<name>.md``, ``fig_<name>.png``) tabulates NMAC/episode with 95 % Student-t
intervals and the paired difference against no filter under the same threat, the mean
minimum separation and the mean delay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uas_sep_env.bounds import PAPER_BOUNDS, GNSSBounds
from uas_sep_env.stages.stack import NO_FILTER, StageStack

from .stats import finite_values, mean_ci, nmac_by_episode, paired_difference
from .study import Study, StudyConfig

__all__ = ["THREAT_R", "THREAT_MODELS", "FilterSpec", "ThreatsSuite", "THREAT_FILTERS", "FILTERS_28",
           "FILTERS_SIMPLEX", "FILTERS_BOUNDS", "HEADING_KAPPA_RAD", "THREATS", "THREATS_FILTERS",
           "THREATS_SIMPLEX", "THREATS_BOUNDS", "threats_study", "threats_filters_study", "write_threats_report",
           "write_threats_filters_report"]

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


@dataclass(frozen=True)
class FilterSpec:
    """One filter column of a threats study.

    Attributes:
        name: Registered filter name (or ``NO_FILTER``).
        bounds: ``kappa`` of the filter's set (and of the threat it is flown against).
        R_max: The filter's assumed bound in [0, 1].
        params: Other keyword arguments of the filter (``StageStack.filter_params``).
    """

    name: str
    bounds: GNSSBounds = PAPER_BOUNDS
    R_max: float = R_MAX
    params: dict[str, Any] = field(default_factory=dict)


HEADING_BOUNDS = GNSSBounds(kappa_heading_rad=HEADING_KAPPA_RAD)
THREAT_FILTERS: dict[str, FilterSpec] = {
    "no filter": FilterSpec(NO_FILTER),
    "observation": FilterSpec("observation"),
    "CBF": FilterSpec("action"),
}
"""Study ``threats`` (issue 11): label -> filter, under every threat."""
HEADING_AWARE_FILTERS: dict[str, FilterSpec] = {
    "observation, heading-aware": FilterSpec("observation", HEADING_BOUNDS),
    "CBF, heading-aware": FilterSpec("action", HEADING_BOUNDS),
}
"""Study ``threats``: filters flown against the heading attack only."""
FILTERS_28: dict[str, FilterSpec] = {
    "no filter": FilterSpec(NO_FILTER),
    "predictive": FilterSpec("predictive"),
    "certified": FilterSpec("certified", R_max=1.0, params={"fallback": "nominal"}),
}
"""Study ``threats_filters`` (issue 28): label -> filter, under every threat (the certified
filter at the bound its guarantee needs for every ``R`` of the study)."""
HEADING_AWARE_28: dict[str, FilterSpec] = {"predictive, heading-aware": FilterSpec("predictive", HEADING_BOUNDS)}
FILTERS_SIMPLEX: dict[str, FilterSpec] = {
    "no filter": FilterSpec(NO_FILTER),
    "certified, predictive fallback": FilterSpec("certified", R_max=1.0,
                                                 params={"fallback": "predictive", "fallback_R_max": 0.7}),
}
"""Study ``threats_simplex`` (issue 28): label -> filter, under every threat."""
FILTERS_BOUNDS: dict[str, FilterSpec] = {
    "no filter": FilterSpec(NO_FILTER),
    "predictive": FilterSpec("predictive"),
    "predictive, accuracy bounds": FilterSpec("predictive", params={"aircraft_bounds": "accuracy"}),
    "certified": FilterSpec("certified", R_max=1.0, params={"fallback": "nominal"}),
    "certified, accuracy bounds": FilterSpec("certified", R_max=1.0,
                                             params={"fallback": "nominal", "aircraft_bounds": "accuracy"}),
}
"""Study ``threats_bounds`` (issue 28): the predictive and certified filters with one fleet-wide
``R_max`` or per-aircraft bounds from the broadcast accuracy, under the two models that
broadcast one (Gauss-Markov bias, dropout)."""


def _config(threat: str, R: float, label: str, spec: FilterSpec, model: str | None,
            params: dict[str, Any]) -> StudyConfig:
    stack = StageStack(threat=model, R=R if model else 0.0, filter=spec.name, R_max=spec.R_max, bounds=spec.bounds,
                       threat_params=dict(params), filter_params=dict(spec.params))
    return StudyConfig(f"{threat}, R={R:g}, {label}", "ppo", stack, SCENARIO,
                       {"threat_model": threat, "R": R, "filter": label})


@dataclass(frozen=True)
class ThreatsSuite:
    """A threats study: (nominal + :data:`THREAT_MODELS` x :data:`THREAT_R`) x ``filters``,
    plus ``heading_aware`` against the heading attack; the shipped PPO, 100 paired episodes.

    Attributes:
        name: The study's name (the report is ``<name>.md`` and ``fig_<name>.png``).
        filters: Label -> filter, flown under every threat and nominally (holds ``"no filter"``,
            the paired reference).
        heading_aware: Label -> filter, flown against the heading attack only.
        r_max_text: How the report's title states the filters' ``R_max``.
        candidate: A label of ``filters`` judged against issue 28's target (:func:`target_table`),
            or ``None``.
        threat_models: The settings of :data:`THREAT_MODELS` flown (default: all).
    """

    name: str
    filters: dict[str, FilterSpec]
    heading_aware: dict[str, FilterSpec]
    r_max_text: str
    candidate: str | None = None
    threat_models: tuple[str, ...] = tuple(THREAT_MODELS)

    def study(self) -> Study:
        configs = [_config("nominal", 0.0, label, spec, None, {}) for label, spec in self.filters.items()]
        for threat in self.threat_models:
            model, params = THREAT_MODELS[threat]
            filters = dict(self.filters)
            if model == "heading":
                filters.update(self.heading_aware)
            for R in THREAT_R:
                for label, spec in filters.items():
                    configs.append(_config(threat, R, label, spec, model, params))
        return Study(self.name, tuple(configs))

    def write_report(self, study: Study, results: dict[str, list[dict[str, Any]]], out_dir: Path) -> list[Path]:
        """``<name>.md`` (the table) and ``fig_<name>.png`` (NMAC/episode against R per threat
        model, one line per filter)."""
        out_dir.mkdir(parents=True, exist_ok=True)
        table = out_dir / f"{self.name}.md"
        table.write_text(
            f"# GNSS threat models x safety filters (shipped nominal PPO, scenario {SCENARIO}, "
            f"{self.r_max_text}, {study.episodes} paired episodes)\n\n"
            "± is the half-width of the 95 % Student-t interval; Δ is paired by episode against no filter under the "
            "same threat and R; separation is the per-episode mean of each flight's minimum separation; delay is the "
            "mean per-flight delay against the nominal flight time.\n\n" + threats_table(study, results) + "\n"
            + ("" if self.candidate is None else "\n" + target_table(study, results, self.candidate) + "\n"))
        figure = out_dir / f"fig_{self.name}.png"
        _figure(_grid(study, results), [*self.filters], [*self.heading_aware], self.r_max_text, figure,
                self.threat_models)
        return [table, figure]


THREATS = ThreatsSuite("threats", THREAT_FILTERS, HEADING_AWARE_FILTERS, f"R_max = {R_MAX}")
THREATS_FILTERS = ThreatsSuite("threats_filters", FILTERS_28, HEADING_AWARE_28,
                               f"R_max = {R_MAX}, certified 1.0", candidate="certified")
THREATS_BOUNDS = ThreatsSuite("threats_bounds", FILTERS_BOUNDS, {},
                              f"predictive R_max = {R_MAX}, certified 1.0, uniform or per-aircraft bounds",
                              threat_models=("Gauss-Markov bias", "dropout (hold)"))
THREATS_SIMPLEX = ThreatsSuite("threats_simplex", FILTERS_SIMPLEX, {},
                               "certified R_max 1.0 with a predictive fallback R_max 0.7",
                               candidate="certified, predictive fallback")


def threats_study() -> Study:
    """Study ``threats``: (nominal + threat models x R) x {none, observation, CBF}."""
    return THREATS.study()


def threats_filters_study() -> Study:
    """Study ``threats_filters``: (nominal + threat models x R) x {none, predictive, certified}."""
    return THREATS_FILTERS.study()


def write_threats_report(study: Study, results: dict[str, list[dict[str, Any]]], out_dir: Path) -> list[Path]:
    """``threats.md`` and ``fig_threats.png``."""
    return THREATS.write_report(study, results, out_dir)


def write_threats_filters_report(study: Study, results: dict[str, list[dict[str, Any]]],
                                 out_dir: Path) -> list[Path]:
    """``threats_filters.md`` and ``fig_threats_filters.png``."""
    return THREATS_FILTERS.write_report(study, results, out_dir)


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


def target_table(study: Study, results: dict[str, list[dict[str, Any]]], candidate: str) -> str:
    """Issue 28's target for ``candidate``, one row per threat and ``R``: not significantly worse
    than no filter (the paired 95 % interval's lower end <= 0), and significantly better (its
    upper end < 0) wherever the unfiltered mean exceeds 1 NMAC/episode."""
    grid = _grid(study, results)
    lines = [f"Target (issue 28) for the {candidate} filter: not significantly worse than no filter in any row, "
             "significantly better where unfiltered exceeds 1 NMAC/episode (paired 95 % intervals).\n",
             f"| threat | R | no filter NMAC / episode | Δ {candidate} vs no filter [95 % CI] | difference | needed "
             "| target |", "|---|---:|---:|---:|---|---|---|"]
    met = judged = missing = 0
    for (threat, R, name), records in grid.items():
        base = grid.get((threat, R, "no filter"))
        if name != candidate:
            continue
        if not records or not base:
            lines.append(f"| {threat} | {R:g} | | (not run) | | | |")
            missing += 1
            continue
        d = paired_difference(nmac_by_episode(records), nmac_by_episode(base))
        worse, better, needs_better = d.low > 0, d.high < 0, d.mean_b > 1.0
        ok = not worse and (better or not needs_better)
        met, judged = met + ok, judged + 1
        difference = "significantly worse" if worse else "significantly better" if better else "not significant"
        lines.append(f"| {threat} | {R:g} | {d.mean_b:.2f} | {d.text} | {difference} | "
                     f"{'better' if needs_better else 'not worse'} | {'met' if ok else '**not met**'} |")
    verdict = "met" if met == judged and not missing else "not met"
    lines.append(f"\nTarget {verdict}: met in {met} of {judged} rows judged" + (f", {missing} rows not run." if missing
                                                                              else "."))
    return "\n".join(lines)


def _figure(grid: dict[tuple[str, float, str], list[dict[str, Any]]], filters: list[str], heading_aware: list[str],
            r_max_text: str, path: Path, threat_models: tuple[str, ...] = tuple(THREAT_MODELS)) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    threats = list(threat_models)
    fig = Figure(figsize=(4 * len(threats), 4), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(threats), sharey=True)
    for ax, threat in zip(axes, threats, strict=True):
        for name in [*filters, *heading_aware]:
            xs = [0.0, *THREAT_R]
            points = [(R, mean_ci(finite_values(grid.get((threat if R else "nominal", R, name), []), "nmac_count")))
                      for R in xs]
            points = [(R, m) for R, m in points if math.isfinite(m[0])]
            if len(points) < 2 or (name in heading_aware and threat != "heading attack"):
                continue
            ax.errorbar([R for R, _ in points], [m for _, (m, _) in points],
                        yerr=[h if math.isfinite(h) else 0.0 for _, (_, h) in points],
                        marker="o", ms=3, capsize=2, label=name)
        ax.set_title(threat)
        ax.set_xlabel("intensity R (bound R kappa)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("NMAC / episode (95 % CI)")
    axes[0].set_yscale("symlog", linthresh=0.1)
    # the panel that holds every filter
    axes[threats.index("heading attack") if "heading attack" in threats else -1].legend(fontsize=7)
    fig.suptitle(f"GNSS threat models x filters, shipped PPO, {SCENARIO} ({r_max_text})")
    fig.tight_layout()
    fig.savefig(path)
