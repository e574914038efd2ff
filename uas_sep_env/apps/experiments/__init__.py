"""Experiment sweeps that reproduce the seed paper's evaluation: fast, resumable, distributable.

* :mod:`~uas_sep_env.apps.experiments.spec` -- sweep definitions (frozen, validated dataclasses;
  TOML/JSON files with unknown-key errors; presets ``paper`` and ``quick``) and grid expansion;
* :mod:`~uas_sep_env.apps.experiments.runner` -- chunks of (configuration, episode) rows run as
  one batched env with per-row ``R`` / ``R_max`` / ``alpha_s`` (paired seeds);
* :mod:`~uas_sep_env.apps.experiments.store` -- the resumable JSONL results file;
* :mod:`~uas_sep_env.apps.experiments.sweep` -- :func:`run_sweep` on the local (multiprocess) or
  Ray backend;
* :mod:`~uas_sep_env.apps.experiments.stats` -- means, standard errors, paired differences;
* :mod:`~uas_sep_env.apps.experiments.report` -- the paper's figures and Table I.

Example::

    >>> from uas_sep_env.apps.experiments import load_sweep
    >>> sweep = load_sweep("paper")
    >>> len(sweep.configurations()), sweep.total_episodes
    (357, 35700)

Command line: ``uas-sep sweep paper`` then ``uas-sep report results/paper.jsonl``.
"""

from __future__ import annotations

from .report import Results, load_results, table1_markdown, write_report
from .runner import Chunk, ChunkResult, WorkUnit, build_policy, plan_chunks, run_chunk
from .spec import (
    FILTERS,
    PRESETS,
    DegradationSpec,
    EnvSpec,
    FilterGrid,
    PolicySpec,
    RunConfig,
    SweepDefinition,
    load_sweep,
    preset_path,
    sweep_from_dict,
)
from .stats import Estimate, PairedDifference, estimate, paired_difference
from .store import (
    RecordPlan,
    ResultsFileError,
    ResultsHeaderError,
    ResultsMismatchError,
    ResultsPlanError,
    ResultsStore,
    read_results,
)
from .sweep import SweepSummary, run_sweep, sweep_fingerprint

__all__ = [
    "FILTERS", "PRESETS", "DegradationSpec", "EnvSpec", "FilterGrid", "PolicySpec", "RunConfig",
    "SweepDefinition", "load_sweep", "preset_path", "sweep_from_dict",
    "Chunk", "ChunkResult", "WorkUnit", "build_policy", "plan_chunks", "run_chunk",
    "ResultsStore", "ResultsFileError", "ResultsMismatchError", "ResultsPlanError", "ResultsHeaderError",
    "RecordPlan", "read_results",
    "SweepSummary", "run_sweep", "sweep_fingerprint",
    "Estimate", "PairedDifference", "estimate", "paired_difference",
    "Results", "load_results", "table1_markdown", "write_report",
]
