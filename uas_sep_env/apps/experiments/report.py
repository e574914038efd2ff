"""Turn a results file into the paper's figures (PNG) and Table I (Markdown).

Figures (``fig_*.png``; shaded bands are +/- one standard error over episodes):

* ``fig_action_filter.png`` / ``fig_observation_filter.png`` -- NMACs per episode and mean
  minimum separation versus ``R``, one curve per ``R_max`` (``alpha`` = 5 s), with the
  unfiltered policy (paper Figs. 3 and 5);
* ``fig_cbf_rates.png`` -- action-filter override and infeasibility rates (paper Fig. 4);
* ``fig_alpha_action.png`` / ``fig_alpha_observation.png`` -- ``alpha`` sensitivity at
  ``R_max`` = 0.7 (paper Figs. 7 and 8);
* ``fig_compare_rmax04.png`` -- none vs action vs observation filter at ``R_max`` = 0.4
  (paper Fig. 6);
* ``fig_tradeoff.png`` -- beyond the paper: NMACs versus mean delay and versus throughput,
  one point per filter and ``R_max`` (averaged over ``R``).

Tables: ``table1.md`` (paper Table I: unfiltered vs observation-filtered NMACs at
``R_max`` = 0.7, ``alpha`` = 5 s, with the reduction, paired 95 % intervals and the
paper's numbers beside ours, plus mean minimum separation) and ``summary.md`` (every
filter setting averaged over ``R``: safety, efficiency, filter activity), and
``configurations.csv`` (mean and SE of every metric per configuration).
"""

from __future__ import annotations

import logging
import math
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .stats import Estimate, by_episode, estimate, mean_over, paired_difference
from .store import RecordPlan, ResultsFileError, read_results

__all__ = ["Results", "load_results", "header_plan", "write_report", "table1_markdown", "summary_markdown",
           "PAPER_TABLE1", "TABLE1_R"]

logger = logging.getLogger(__name__)

TABLE1_R: tuple[float, ...] = (0.0, 0.25, 0.35, 0.5, 0.75, 1.0)
"""Degradation levels listed in the paper's Table I."""

PAPER_TABLE1: dict[Any, tuple[float, float]] = {
    0.0: (0.02, 0.08), 0.25: (0.19, 0.02), 0.35: (0.19, 0.01), 0.5: (0.31, 0.01),
    0.75: (0.23, 0.01), 1.0: (0.67, 0.08), "mean": (0.24, 0.02), "min_separation_m": (250.0, 375.0),
}
"""The paper's Table I (NMAC per episode, unfiltered vs filtered observation, ``R_max`` = 0.7)
and its mean minimum separation (m)."""

_TABLE_R_MAX, _TABLE_ALPHA = 0.7, 5.0
_COMPARE_R_MAX = 0.4


@dataclass(frozen=True)
class Results:
    """Records grouped by configuration.

    Attributes:
        header: The results file header (sweep definition, fingerprint, digests).
        groups: ``(filter, R, R_max, alpha_s) -> records`` (``None`` parameters for ``none``).
    """

    header: dict[str, Any]
    groups: dict[tuple[str, float, float | None, float | None], tuple[dict[str, Any], ...]]

    @property
    def episodes(self) -> int:
        """Records in all."""
        return sum(len(v) for v in self.groups.values())

    def records(self, filter_name: str, R: float, R_max: float | None = None,
                alpha_s: float | None = None) -> tuple[dict[str, Any], ...]:
        """One configuration's records (empty if absent)."""
        key = (filter_name, _r(R), None if R_max is None else _r(R_max), None if alpha_s is None else _r(alpha_s))
        return self.groups.get(key, ())

    def R_values(self, filter_name: str, R_max: float | None = None, alpha_s: float | None = None) -> list[float]:
        """Sorted ``R`` values present for a filter setting."""
        rm = None if R_max is None else _r(R_max)
        al = None if alpha_s is None else _r(alpha_s)
        return sorted(k[1] for k in self.groups if k[0] == filter_name and k[2] == rm and k[3] == al)

    def settings(self, filter_name: str) -> list[tuple[float, float]]:
        """Sorted ``(R_max, alpha_s)`` present for a filter."""
        return sorted({(k[2], k[3]) for k in self.groups if k[0] == filter_name and k[2] is not None})  # type: ignore[misc]

    def curve(self, metric: str, filter_name: str, R_max: float | None = None,
              alpha_s: float | None = None) -> tuple[list[float], list[Estimate]]:
        """``(R values, estimates of metric)`` for one filter setting."""
        rs = self.R_values(filter_name, R_max, alpha_s)
        return rs, [estimate(r.get(metric) for r in self.records(filter_name, x, R_max, alpha_s)) for x in rs]

    def per_episode(self, metric: str, filter_name: str, R: float, R_max: float | None = None,
                    alpha_s: float | None = None) -> dict[int, float]:
        """``episode -> metric`` for one configuration."""
        return by_episode(self.records(filter_name, R, R_max, alpha_s), metric)


def _r(x: float) -> float:
    return round(float(x), 10)


def header_plan(header: dict[str, Any]) -> RecordPlan:
    """The plan of the sweep a results header describes, after checking that the header's
    sweep definition is valid and reproduces the header's fingerprint.

    Raises:
        ResultsFileError: the header holds no valid sweep definition, or one that does not
            match its fingerprint.
    """
    from .spec import sweep_from_dict

    try:
        definition = sweep_from_dict(header.get("sweep"))  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise ResultsFileError(f"the results header holds no valid sweep definition: {exc}") from exc
    extra = header.get("extra")
    if definition.fingerprint(extra if isinstance(extra, dict) else None) != header.get("fingerprint"):
        raise ResultsFileError("the results header's sweep definition does not reproduce its fingerprint "
                               f"{str(header.get('fingerprint'))[:12]}... (the header was edited)")
    return RecordPlan.of(definition)


def load_results(path: str | Path) -> Results:
    """Read and group a results file (see :func:`~uas_sep_env.apps.experiments.store.read_results`):
    every record must belong to the plan and fingerprint of the file's header
    (:func:`header_plan`).

    Raises:
        ResultsFileError: see :func:`~uas_sep_env.apps.experiments.store.read_results`.
    """
    try:
        header, records = read_results(path, header_plan)
    except ResultsFileError as exc:
        if str(path) in str(exc):
            raise
        raise ResultsFileError(f"{path}: {exc}") from exc
    groups: dict[tuple[str, float, float | None, float | None], list[dict[str, Any]]] = defaultdict(list)
    for r in records:
        key = (str(r["filter"]), _r(r["R"]), None if r.get("R_max") is None else _r(r["R_max"]),
               None if r.get("alpha_s") is None else _r(r["alpha_s"]))
        groups[key].append(r)
    return Results(header, {k: tuple(sorted(v, key=lambda r: int(r["episode"]))) for k, v in groups.items()})


# ---------------------------------------------------------------------- tables
def _fmt(e: Estimate, digits: int = 2) -> str:
    if e.n == 0 or math.isnan(e.mean):
        return "--"
    se = "" if math.isnan(e.se) else f" ± {e.se:.{digits}f}"
    return f"{e.mean:.{digits}f}{se}"


def _reduction(unfiltered: float, filtered: float) -> str:
    """Signed relative change filtered vs unfiltered: "−90%" is a 90 % reduction."""
    if not unfiltered or math.isnan(unfiltered) or math.isnan(filtered):
        return "--"
    change = 100 * (filtered / unfiltered - 1)
    return f"{change:+.0f}%".replace("-", "−")


def _ci(d: Any, digits: int = 2) -> str:
    if d.n < 2 or math.isnan(d.low):
        return "--"
    return f"[{d.low:+.{digits}f}, {d.high:+.{digits}f}]"


def _mean_over_r(results: Results, metric: str, filter_name: str, rs: Sequence[float],
                 R_max: float | None = None, alpha_s: float | None = None) -> dict[int, float]:
    return mean_over([results.per_episode(metric, filter_name, r, R_max, alpha_s) for r in rs])


def table1_markdown(results: Results, R_max: float = _TABLE_R_MAX, alpha_s: float = _TABLE_ALPHA,
                    filter_name: str = "observation") -> str:
    """Table I: NMACs per episode, unfiltered vs filtered at ``R_max``, ``alpha_s``.

    Rows are the paper's ``R`` levels present in the results, then the mean over *every*
    ``R`` both configurations have (the paper's "Mean" row averages all 21 levels) and the
    mean minimum separation. Each cell is mean ± SE over episodes; "paired 95 % CI" is the
    interval of filtered − unfiltered over the same seeds.
    """
    rs_f = set(results.R_values(filter_name, R_max, alpha_s))
    rs_n = set(results.R_values("none"))
    common = sorted(rs_f & rs_n)
    if not common:
        return (f"_No Table I: the results lack filter 'none' and '{filter_name}' at "
                f"R_max = {R_max:g}, alpha = {alpha_s:g} s for a common R._\n")
    title = "observation" if filter_name == "observation" else "action"
    lines = [
        f"| R | Unfiltered (ours) | Filtered {title} (ours) | Change (ours) | paired 95% CI of "
        "filtered − unfiltered | Paper unfiltered | Paper filtered |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    rows = [r for r in TABLE1_R if r in common]
    for r in rows:
        a = estimate(x["nmac_count"] for x in results.records("none", r))
        b = estimate(x["nmac_count"] for x in results.records(filter_name, r, R_max, alpha_s))
        d = paired_difference(results.per_episode("nmac_count", filter_name, r, R_max, alpha_s),
                              results.per_episode("nmac_count", "none", r))
        paper = PAPER_TABLE1.get(r, (math.nan, math.nan)) if filter_name == "observation" else (math.nan, math.nan)
        lines.append(f"| {r:.2f} | {_fmt(a)} | {_fmt(b)} | {_reduction(a.mean, b.mean)} | {_ci(d)} | "
                     f"{_paper(paper[0])} | {_paper(paper[1])} |")
    un = _mean_over_r(results, "nmac_count", "none", common)
    fi = _mean_over_r(results, "nmac_count", filter_name, common, R_max, alpha_s)
    d = paired_difference(fi, un)
    ea, eb = estimate(un.values()), estimate(fi.values())
    pm = PAPER_TABLE1["mean"] if filter_name == "observation" else (math.nan, math.nan)
    lines.append(f"| **Mean** (all {len(common)} R) | **{_fmt(ea)}** | **{_fmt(eb)}** | "
                 f"**{_reduction(ea.mean, eb.mean)}** | {_ci(d)} | {_paper(pm[0])} | {_paper(pm[1])} |")
    su = _mean_over_r(results, "mean_min_separation_m", "none", common)
    sf = _mean_over_r(results, "mean_min_separation_m", filter_name, common, R_max, alpha_s)
    ds = paired_difference(sf, su)
    ps = PAPER_TABLE1["min_separation_m"] if filter_name == "observation" else (math.nan, math.nan)
    lines.append(f"| Mean min. separation (m) | {_fmt(estimate(su.values()), 0)} | "
                 f"{_fmt(estimate(sf.values()), 0)} | {ds.mean:+.0f} m | {_ci(ds, 0)} | "
                 f"{_paper(ps[0], 0)} | {_paper(ps[1], 0)} |")
    n_eps = sorted({len(results.records("none", r)) for r in common} |
                   {len(results.records(filter_name, r, R_max, alpha_s)) for r in common})
    lines.append("")
    lines.append(f"_NMAC per episode, mean ± SE over {'/'.join(map(str, n_eps))} episodes per configuration; "
                 f"R_max = {R_max:g}, α = {alpha_s:g} s. Means over R average each episode over the "
                 f"{len(common)} R levels first (paired by seed)._")
    return "\n".join(lines) + "\n"


def _paper(x: float, digits: int = 2) -> str:
    return "--" if math.isnan(x) else f"{x:.{digits}f}"


def summary_markdown(results: Results) -> str:
    """Every filter setting averaged over the ``R`` levels it has: safety (NMAC, min.
    separation), efficiency (delay, throughput, completed flights) and filter activity."""
    lines = ["| filter | R_max | α (s) | R levels | episodes/config | NMAC/episode | min. sep. (m) | "
             "delay (s) | throughput (flights/h) | completed | override rate | infeasible rate |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    settings: list[tuple[str, float | None, float | None]] = [("none", None, None)]
    settings += [("observation", *s) for s in results.settings("observation")]
    settings += [("action", *s) for s in results.settings("action")]
    for f, rm, al in settings:
        rs = results.R_values(f, rm, al)
        if not rs:
            continue
        cells = []
        for metric, digits in (("nmac_count", 3), ("mean_min_separation_m", 0), ("mean_delay_s", 1),
                               ("throughput_per_h", 1), ("completed_fraction", 3), ("override_rate", 3),
                               ("infeasible_rate", 4)):
            cells.append(_fmt(estimate(_mean_over_r(results, metric, f, rs, rm, al).values()), digits))
        eps = sorted({len(results.records(f, r, rm, al)) for r in rs})
        lines.append(f"| {f} | {'--' if rm is None else f'{rm:g}'} | {'--' if al is None else f'{al:g}'} | "
                     f"{len(rs)} | {'/'.join(map(str, eps))} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------- figures
def _band(ax: Any, rs: Sequence[float], est: Sequence[Estimate], label: str, **style: Any) -> None:
    import numpy as np

    m = np.array([e.mean for e in est])
    s = np.nan_to_num(np.array([e.se for e in est]))
    (line,) = ax.plot(rs, m, marker="o", markersize=3, label=label, **style)
    ax.fill_between(rs, m - s, m + s, alpha=0.2, color=line.get_color(), linewidth=0)


def _safety_axes(fig_title: str) -> tuple[Any, Any]:
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    fig.suptitle(fig_title)
    a.set_xlabel("GNSS degradation R")
    a.set_ylabel("NMAC per episode")
    b.set_xlabel("GNSS degradation R")
    b.set_ylabel("mean minimum separation (m)")
    for ax in (a, b):
        ax.grid(alpha=0.3)
    return fig, (a, b)


def _baseline(results: Results, axes: Sequence[Any]) -> None:
    for ax, metric in zip(axes, ("nmac_count", "mean_min_separation_m"), strict=True):
        rs, est = results.curve(metric, "none")
        if rs:
            _band(ax, rs, est, "no filter", color="black", linestyle="--")


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    for ax in fig.axes:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _safety_curves(results: Results, axes: Any, filter_name: str,
                   settings: list[tuple[float, float]], label: Callable[[float, float], str]) -> None:
    """NMAC (left) and minimum separation (right) versus R, one ± SE band per setting."""
    for rm, al in settings:
        for ax, metric in zip(axes, ("nmac_count", "mean_min_separation_m"), strict=True):
            rs, est = results.curve(metric, filter_name, rm, al)
            _band(ax, rs, est, label(rm, al))


def _filter_figure(results: Results, filter_name: str, out: Path) -> Path | None:
    settings = [s for s in results.settings(filter_name) if s[1] == _TABLE_ALPHA]
    if not settings:
        return None
    name = "Action filter (DT-CBF)" if filter_name == "action" else "Observation filter"
    fig, axes = _safety_axes(f"{name} under adversarial GNSS degradation (α = {_TABLE_ALPHA:g} s)")
    _baseline(results, axes)
    _safety_curves(results, axes, filter_name, settings, lambda rm, al: f"R_max = {rm:g}")
    return _save(fig, out / f"fig_{filter_name}_filter.png")


def _alpha_figure(results: Results, filter_name: str, out: Path) -> Path | None:
    settings = [s for s in results.settings(filter_name) if s[0] == _TABLE_R_MAX]
    if len(settings) < 2:
        return None
    name = "Action filter" if filter_name == "action" else "Observation filter"
    fig, axes = _safety_axes(f"{name}: sensitivity to α at R_max = {_TABLE_R_MAX:g}")
    _baseline(results, axes)
    _safety_curves(results, axes, filter_name, settings, lambda rm, al: f"α = {al:g} s")
    return _save(fig, out / f"fig_alpha_{filter_name}.png")


def _rates_figure(results: Results, out: Path) -> Path | None:
    import matplotlib.pyplot as plt

    settings = [s for s in results.settings("action") if s[1] == _TABLE_ALPHA]
    if not settings:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    fig.suptitle(f"Action filter activity (α = {_TABLE_ALPHA:g} s, γ = 0.2)")
    for ax, metric, label in zip(axes, ("override_rate", "infeasible_rate"),
                                 ("override rate (fraction of decisions)", "infeasibility rate"), strict=True):
        for rm, al in settings:
            rs, est = results.curve(metric, "action", rm, al)
            _band(ax, rs, est, f"R_max = {rm:g}")
        ax.set_xlabel("GNSS degradation R")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    return _save(fig, out / "fig_cbf_rates.png")


def _compare_figure(results: Results, out: Path) -> Path | None:
    have = [f for f in ("action", "observation") if (_COMPARE_R_MAX, _TABLE_ALPHA) in results.settings(f)]
    if not have:
        return None
    fig, axes = _safety_axes(f"Action vs observation filtering at R_max = {_COMPARE_R_MAX:g} (α = {_TABLE_ALPHA:g} s)")
    _baseline(results, axes)
    colors = {"action": "tab:green", "observation": "tab:olive"}
    for f in have:
        for ax, metric in zip(axes, ("nmac_count", "mean_min_separation_m"), strict=True):
            rs, est = results.curve(metric, f, _COMPARE_R_MAX, _TABLE_ALPHA)
            _band(ax, rs, est, f"{f} filter", color=colors[f])
    return _save(fig, out / "fig_compare_rmax04.png")


def _tradeoff_figure(results: Results, out: Path) -> Path | None:
    import matplotlib.pyplot as plt

    settings: list[tuple[str, float | None, float | None]] = [("none", None, None)]
    settings += [("observation", *s) for s in results.settings("observation") if s[1] == _TABLE_ALPHA]
    settings += [("action", *s) for s in results.settings("action") if s[1] == _TABLE_ALPHA]
    if len(settings) < 2:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4))
    fig.suptitle("Safety–efficiency trade-off (averaged over R; α = 5 s) — beyond the paper")
    markers = {"none": "s", "observation": "o", "action": "^"}
    colors = {"none": "black", "observation": "tab:olive", "action": "tab:green"}
    for ax, metric, label in zip(axes, ("mean_delay_s", "throughput_per_h"),
                                 ("mean delay per completed flight (s)", "throughput (completed flights per hour)"),
                                 strict=True):
        for f in ("none", "observation", "action"):
            pts = [(rm, al) for g, rm, al in settings if g == f]
            xs, ys, xe, ye, labels = [], [], [], [], []
            for rm, al in pts:
                rs = results.R_values(f, rm, al)
                x = estimate(_mean_over_r(results, metric, f, rs, rm, al).values())
                y = estimate(_mean_over_r(results, "nmac_count", f, rs, rm, al).values())
                xs.append(x.mean)
                ys.append(y.mean)
                xe.append(0 if math.isnan(x.se) else x.se)
                ye.append(0 if math.isnan(y.se) else y.se)
                labels.append("" if rm is None else f"{rm:g}")
            ax.errorbar(xs, ys, xerr=xe, yerr=ye, marker=markers[f], linestyle="-" if len(xs) > 1 else "none",
                        color=colors[f], label=f"{f} filter" if f != "none" else "no filter", capsize=2)
            for x, y, t in zip(xs, ys, labels, strict=True):
                if t:
                    ax.annotate(f"R_max={t}", (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
        ax.set_xlabel(label)
        ax.set_ylabel("NMAC per episode")
        ax.grid(alpha=0.3)
    return _save(fig, out / "fig_tradeoff.png")


CSV_METRICS: tuple[str, ...] = ("nmac_count", "mean_min_separation_m", "mean_delay_s", "mean_delay_fraction",
                                "throughput_per_h", "completed_fraction", "speed_changes", "override_rate",
                                "infeasible_rate", "decisions")
"""Metrics summarised per configuration in ``configurations.csv``."""


def configurations_csv(results: Results, path: Path) -> Path:
    """One row per configuration: its fields, the episode count, and mean and SE of
    :data:`CSV_METRICS` (a compact companion of the per-episode JSONL)."""
    import csv

    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["filter", "R", "R_max", "alpha_s", "episodes"]
                        + [f"{m}_{s}" for m in CSV_METRICS for s in ("mean", "se")])
        order = {"none": 0, "observation": 1, "action": 2}
        for key in sorted(results.groups, key=lambda k: (order.get(k[0], 9), k[2] or 0, k[3] or 0, k[1])):
            records = results.groups[key]
            row: list[Any] = [key[0], key[1], "" if key[2] is None else key[2], "" if key[3] is None else key[3],
                              len(records)]
            for m in CSV_METRICS:
                e = estimate(r.get(m) for r in records)
                row += ["" if math.isnan(e.mean) else f"{e.mean:.6g}", "" if math.isnan(e.se) else f"{e.se:.6g}"]
            writer.writerow(row)
    return path


def write_report(results_path: str | Path, out_dir: str | Path) -> list[Path]:
    """Write every figure and table that the results support into ``out_dir``.

    Returns:
        The files written (figures whose configurations are absent are skipped, logged).

    Raises:
        ResultsFileError: the results cannot be used (see :func:`load_results`), or hold no
            episode records.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    results = load_results(results_path)
    if not results.episodes:
        raise ResultsFileError(f"{results_path} holds a header but no episode records yet: nothing to report")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for make in (lambda: _filter_figure(results, "action", out), lambda: _filter_figure(results, "observation", out),
                 lambda: _rates_figure(results, out), lambda: _alpha_figure(results, "action", out),
                 lambda: _alpha_figure(results, "observation", out), lambda: _compare_figure(results, out),
                 lambda: _tradeoff_figure(results, out)):
        path = make()
        if path is not None:
            written.append(path)
    sweep = results.header.get("sweep", {})
    head = (f"Results `{Path(results_path).name}`: sweep `{sweep.get('name')}`, {results.episodes} episodes in "
            f"{len(results.groups)} configurations, policy `{sweep.get('policy', {}).get('kind')}` "
            f"(digest {str(results.header.get('extra', {}).get('policy_digest', ''))[:12]}).\n\n")
    table1 = out / "table1.md"
    table1.write_text("### Table I — observation filter (paper)\n\n" + head + table1_markdown(results)
                      + "\n### Same table for the action filter (not in the paper)\n\n"
                      + table1_markdown(results, filter_name="action"))
    summary = out / "summary.md"
    summary.write_text("### Every filter setting, averaged over R\n\n" + head + summary_markdown(results))
    written += [table1, summary, configurations_csv(results, out / "configurations.csv")]
    logger.info("report: wrote %s", ", ".join(p.name for p in written))
    return written

