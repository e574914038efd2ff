"""The named studies beyond the paper, and their reports.

Each entry of :data:`STUDIES` builds a :class:`~.study.Study` (``uas-sep study NAME``) and
writes its tables and figures from the results (``uas-sep study NAME --report``):

* ``density`` -- the safety-efficiency trade-off across traffic densities (issue 12): the
  default routes with 30, 65, 100 and 130 flights over the same 900 s spawn window, no
  filter / observation filter / CBF filter (``R_max`` 0.7), nominal and adversarial
  ``R = 0.5``, the shipped nominal PPO.
* ``predictive`` -- the R axis x no filter, CBF (Algorithm 1), the predictive filter and its
  variants, the observation filter alone and with the predictive filter (issue 15; see
  :mod:`.studies_predictive`).
* ``robust`` -- {nominal, robust PPO} x {no filter, observation filter R_max 0.4 / 0.7, CBF
  R_max 0.7} x the R axis: complementary, redundant or in conflict (issue 12; see
  :mod:`.studies_robust`).
* ``threats`` -- the per-aircraft GNSS threat models (Gauss-Markov bias, dropout, spoofing,
  heading attack, policy-gradient attack) at three intensities x no filter / observation
  filter / CBF filter (issue 11; see :mod:`.studies_threats`).
* ``threats_filters`` -- the same threat models and intensities x no filter / the predictive
  filter / the certified filter (issue 28; see :mod:`.studies_threats`).
* ``threats_bounds`` -- Gauss-Markov bias and dropout x R x the predictive and certified
  filters with a fleet-wide or a per-aircraft (broadcast accuracy) bound (issue 28).
* ``threats_simplex`` -- the same x no filter / the certified filter with the predictive
  filter as its recovery filter (issue 28; see :mod:`.studies_threats`).
* ``saferl`` -- the R axis x nominal PPO, nominal PPO + observation filter, PPO-Lagrangian
  with and without it, robust PPO: NMAC/episode, episode cost, delay (issue 16; see
  :mod:`.studies_saferl`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from uas_sep_env.stages.stack import NO_FILTER, StageStack

from .stats import finite_values, mean_ci, paired_difference
from .study import Study, StudyConfig, read_study

__all__ = ["StudyEntry", "STUDIES", "study_names", "density_study", "write_density_report"]


@dataclass(frozen=True)
class StudyEntry:
    """A named study: how to build it and how to report it.

    A study is either a :class:`~.study.Study` (``build``; ``report(study, results,
    out_dir)``) or, where its settings form a grid of the sweep runner (one policy, one
    scenario, R x filter x R_max), a shipped sweep preset (``sweep``; ``report(results_path,
    out_dir)``): the sweep runner batches a grid's settings into 512-row chunks, several times
    faster than flying them setting by setting.
    """

    name: str
    description: str
    build: Callable[[], Study] | None
    report: Callable[..., list[Path]]
    sweep: str | None = None


FILTER_LABELS = {NO_FILTER: "no filter", "observation": "observation filter", "action": "CBF filter"}




# ---------------------------------------------------------------------- density (issue 12)
DENSITIES = (30, 65, 100, 130)
PAPER_DENSITY = 65
"""The default scenario's flights per episode: the paper sweep's settings."""

_SWEEP_FILTER = {NO_FILTER: "none", "observation": "observation", "action": "action"}


def _paper_density_rows(paper_results: Path, episodes: int) -> dict[tuple[int, float, str], list[dict[str, Any]]]:
    """The 65-flight settings (R 0 and 0.5 x the three filters, R_max 0.7) from the paper sweep."""
    from .paper_rows import paper_sweep_rows

    rows = paper_sweep_rows({f: (_SWEEP_FILTER[f], None if f == NO_FILTER else 0.7) for f in _SWEEP_FILTER},
                            (0.0, 0.5), episodes, paper_results)
    return {(PAPER_DENSITY, R, f): records for (f, R), records in rows.items()}


def density_study() -> Study:
    """Densities x filters x {nominal, R = 0.5}, the shipped PPO, 100 paired episodes.

    Nominal is the adversary at ``R = 0`` (the identity, tested equal to no threat), so the two
    intensities of a density and filter share one batch. The default density (65 flights: the
    default scenario itself) is not flown: its six settings are the paper sweep's episodes
    (same seeds), read by the report."""
    configs = []
    for flights in DENSITIES:
        if flights == PAPER_DENSITY:
            continue
        for R in (0.0, 0.5):
            for filter_name in (NO_FILTER, "observation", "action"):
                stack = StageStack(threat="adversarial", R=R, filter=filter_name, R_max=0.7)
                configs.append(StudyConfig(f"{flights} flights, {stack.label()}", "ppo", stack,
                                           f"default@{flights}", {"density": flights}))
    return Study("density", tuple(configs))




def write_density_report(study: Study, results: dict[str, list[dict[str, Any]]], out_dir: Path) -> list[Path]:
    """``density.md`` (NMAC/episode, delay, throughput per density, filter and R, with paired
    95 % intervals of each filter against no filter) and ``fig_density_tradeoff.png``."""
    from .paper_rows import PAPER_RESULTS

    out_dir.mkdir(parents=True, exist_ok=True)
    flown = {(c.tags["density"], c.stack.R, c.stack.filter): results.get(c.label) for c in study.configs}
    paper = _paper_density_rows(PAPER_RESULTS, study.episodes)
    by_key = {(d, R, f): (paper if d == PAPER_DENSITY else flown).get((d, R, f))
              for d in DENSITIES for R in (0.0, 0.5) for f in (NO_FILTER, "observation", "action")}
    lines = ["| flights / episode | R | filter | NMAC / episode | Δ NMAC vs no filter [95 % CI] | mean delay (s) "
             "| completed flights / h | mean min separation (m) |", "|---:|---:|---|---:|---:|---:|---:|---:|"]
    for (density, R, filter_name), records in by_key.items():
        if not records:
            lines.append(f"| {density} | {R:g} | {FILTER_LABELS[filter_name]} | (not run) | | | | |")
            continue
        nmac, half = mean_ci(finite_values(records, "nmac_count"))
        base = by_key.get((density, R, NO_FILTER))
        delta = ""
        if filter_name != NO_FILTER and base:
            d = paired_difference({r["episode"]: r["nmac_count"] for r in records},
                                  {r["episode"]: r["nmac_count"] for r in base})
            delta = d.text
        delay, _ = mean_ci(finite_values(records, "mean_delay_s"))
        throughput, _ = mean_ci(finite_values(records, "throughput_per_h"))
        separation, _ = mean_ci(finite_values(records, "mean_min_separation_m"))
        lines.append(f"| {density} | {R:g} | {FILTER_LABELS[filter_name]} | {nmac:.2f} ± {half:.2f} | {delta} | "
                     f"{delay:+.1f} | {throughput:.0f} | {separation:.0f} |")
    table = out_dir / "density.md"
    table.write_text("# Traffic density: safety vs efficiency (shipped nominal PPO, 100 paired episodes)\n\n"
                     "± is the half-width of the 95 % Student-t interval over episodes; Δ is paired by episode. "
                     "The 65-flight rows (the default scenario) are the paper sweep's episodes, same seeds.\n\n"
                     + "\n".join(lines) + "\n")
    figure = out_dir / "fig_density_tradeoff.png"
    _density_figure(by_key, figure)
    return [table, figure]


def _density_figure(by_key: dict[tuple[int, float, str], Any], path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4 * len(DENSITIES), 4), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(DENSITIES), sharey=True)
    colours = {NO_FILTER: "black", "observation": "tab:green", "action": "tab:orange"}
    markers = {0.0: "o", 0.5: "s"}
    for ax, density in zip(axes, DENSITIES, strict=True):
        for (d, R, filter_name), records in by_key.items():
            if d != density or not records:
                continue
            nmac, n_half = mean_ci(finite_values(records, "nmac_count"))
            delay, d_half = mean_ci(finite_values(records, "mean_delay_s"))
            ax.errorbar(delay, nmac, xerr=d_half, yerr=n_half, marker=markers[R], color=colours[filter_name],
                        capsize=2, ls="none", label=f"{FILTER_LABELS[filter_name]}, R = {R:g}")
        ax.set_title(f"{density} flights / episode")
        ax.set_xlabel("mean delay per flight (s)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("NMAC / episode (95 % CI)")
    axes[-1].legend(fontsize=7)
    fig.suptitle("Safety-efficiency trade-off by traffic density (shipped PPO; filters at R_max = 0.7)")
    fig.tight_layout()
    fig.savefig(path)


STUDIES: dict[str, StudyEntry] = {
    "density": StudyEntry("density", "traffic density x filters x {nominal, R = 0.5} (issue 12)", density_study,
                          write_density_report),
}


def _register_sweep_studies() -> None:
    from .studies_predictive import write_predictive_report
    from .studies_robust import write_robust_report

    STUDIES["predictive"] = StudyEntry("predictive", "R axis x action filters, R_max 0.7 (issue 15)", None,
                                       write_predictive_report, sweep="predictive")
    STUDIES["robust"] = StudyEntry("robust", "{nominal, robust PPO} x filters x R axis (issue 12)", None,
                                   write_robust_report, sweep="robust")


_register_sweep_studies()


def _register_threats() -> None:
    from .studies_threats import (
        THREATS_BOUNDS,
        THREATS_SIMPLEX,
        threats_filters_study,
        threats_study,
        write_threats_filters_report,
        write_threats_report,
    )

    STUDIES["threats"] = StudyEntry("threats", "GNSS threat models x R x {none, observation, CBF}, R_max 0.7 "
                                    "(issue 11)", threats_study, write_threats_report)
    STUDIES["threats_filters"] = StudyEntry("threats_filters", "GNSS threat models x R x {none, predictive R_max "
                                            "0.7, certified R_max 1.0} (issue 28)", threats_filters_study,
                                            write_threats_filters_report)
    STUDIES["threats_simplex"] = StudyEntry("threats_simplex", "GNSS threat models x R x {none, certified R_max "
                                            "1.0 with a predictive fallback R_max 0.7} (issue 28)",
                                            THREATS_SIMPLEX.study, THREATS_SIMPLEX.write_report)
    STUDIES["threats_bounds"] = StudyEntry("threats_bounds", "Gauss-Markov and dropout x R x {none, predictive, "
                                           "certified} with uniform or accuracy bounds (issue 28)",
                                           THREATS_BOUNDS.study, THREATS_BOUNDS.write_report)


_register_threats()


def _register_saferl() -> None:
    from .studies_saferl import saferl_study, write_saferl_report

    STUDIES["saferl"] = StudyEntry("saferl", "R axis x nominal / filtered / PPO-Lagrangian / robust PPO (issue 16)",
                                   saferl_study, write_saferl_report)


_register_saferl()


def study_names() -> tuple[str, ...]:
    return tuple(STUDIES)


def default_results(name: str) -> Path:
    """Where ``uas-sep study NAME`` writes: ``results/<sweep>.jsonl`` for sweep studies,
    ``results/study_<name>.jsonl`` otherwise."""
    entry = STUDIES[name]
    return Path("results") / (f"{entry.sweep}.jsonl" if entry.sweep else f"study_{name}.jsonl")


def report(name: str, results_path: Path, out_dir: Path, episodes: int | None = None) -> list[Path]:
    """Write the report of study ``name`` from its results file."""
    entry = STUDIES[name]
    if not Path(results_path).is_file() and Path(f"{results_path}.gz").is_file():
        results_path = Path(f"{results_path}.gz")  # the committed archive
    if entry.sweep is not None:
        return entry.report(Path(results_path), out_dir, episodes=episodes or 100)
    assert entry.build is not None
    study = entry.build()
    if episodes is not None:
        study = study.with_episodes(episodes)
    return entry.report(study, read_study(results_path, study), out_dir)
