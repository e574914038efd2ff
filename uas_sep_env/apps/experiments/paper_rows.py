"""Settings of a sweep's results selected by name (the paper sweep's, reused by studies).

The paper sweep (``results/paper.jsonl.gz``) flew the shipped nominal PPO on seeds 0-99 at
every ``R`` of the paper grid with no filter and, among others, the observation and CBF
filters at ``R_max`` 0.4 and 0.7 (alpha 5 s, gamma 0.2, the paper's solver). A study that
compares against those settings reads them here instead of flying them again: the episodes
are paired with the study's own (episode ``k`` is seed ``k`` in both).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

__all__ = ["PAPER_RESULTS", "paper_sweep_rows"]

PAPER_RESULTS = Path("results/paper.jsonl.gz")


def paper_sweep_rows(selections: Mapping[str, tuple[str, float | None]], R_values: Iterable[float],
                     episodes: int = 100, path: Path = PAPER_RESULTS) -> dict[tuple[str, float], list[dict[str, Any]]]:
    """``(name, R) -> records`` of a sweep's results (by default the paper sweep's).

    Args:
        selections: ``name -> (sweep filter, R_max)``; sweep filter names as in
            :data:`~uas_sep_env.apps.experiments.spec.FILTERS` (``"none"`` with ``R_max``
            ``None``; the others at alpha 5 s).
        R_values: The degradation intensities wanted.
        episodes: Episodes ``0 .. episodes - 1`` of each setting.
        path: The sweep's results file; missing: every list is empty.
    """
    from .store import read_results

    R_values = tuple(R_values)
    grid: dict[tuple[str, float], list[dict[str, Any]]] = {(n, R): [] for n in selections for R in R_values}
    if not Path(path).is_file():
        return grid
    by_setting = {(f, None if r_max is None else float(r_max)): name for name, (f, r_max) in selections.items()}
    R_keys = {round(float(R), 10): R for R in R_values}
    _, records = read_results(path)
    for r in records:
        if r.get("filter") != "none" and r.get("alpha_s") != 5.0:
            continue
        r_max = r.get("R_max")
        name = by_setting.get((r.get("filter"), None if r_max is None else float(r_max)))
        R = R_keys.get(round(float(r.get("R", -1.0)), 10))
        if name is None or R is None or int(r["episode"]) >= episodes:
            continue
        grid[(name, R)].append(r)
    return grid
