"""``uas-sep sweep`` and ``uas-sep report``: argument parsers and command functions."""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .spec import SweepDefinition

__all__ = ["add_sweep_parser", "add_report_parser", "add_compare_parser", "run_sweep_command", "run_report_command",
           "run_compare_command", "planned_chunks", "sweep_source"]


def sweep_source(text: str) -> str:
    """``text`` if it names a shipped sweep or a ``.toml`` / ``.json`` file.

    Raises:
        ValueError: anything else; the message lists the named sweeps (and the closest one).
    """
    import difflib

    from .spec import PRESETS

    if text in PRESETS or Path(text).suffix in (".toml", ".json"):
        return text
    close = difflib.get_close_matches(text, PRESETS, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise ValueError(f"unknown sweep {text!r}{hint}: give a named sweep ({', '.join(PRESETS)}) or a .toml/.json "
                     "sweep file")


def planned_chunks(definition: SweepDefinition, rows_per_chunk: int, workers: int = 1) -> int:
    """How many chunks :func:`~uas_sep_env.apps.experiments.runner.plan_chunks` makes for a fresh
    run of ``definition`` on ``workers``, counted without building the work units (per
    filter, ``u`` units are cut into ``ceil(u / rows)`` chunks of equal size, and the last
    chunk into ``workers`` parts, as the planner does)."""
    from .spec import FILTERS

    per_filter: dict[str, int] = {}
    for config in definition.configurations():
        per_filter[config.filter] = per_filter.get(config.filter, 0) + 1
    count, last = 0, (-1, -1, 0)  # (first episode, filter order, rows) of the plan's last chunk
    for name, configs in per_filter.items():
        units = configs * definition.episodes
        size = math.ceil(units / math.ceil(units / rows_per_chunk))
        chunks = math.ceil(units / size)
        count += chunks
        start = (chunks - 1) * size  # units are episode-major: unit i flies episode i // configs
        last = max(last, (start // configs, FILTERS.index(name), units - start))
    return count + min(workers, last[2]) - 1 if count else 0


def add_sweep_parser(sub: argparse._SubParsersAction,  # type: ignore[type-arg]
                     int_arg: Callable[..., Callable[[str], int]]) -> argparse.ArgumentParser:
    """Register ``sweep`` on the ``uas-sep`` subcommand parser (``int_arg``: the CLI's
    bounded-integer argument type, :func:`uas_sep_env.apps.cli.int_arg`)."""
    positive = int_arg(1)
    p = sub.add_parser(
        "sweep", help="run (or resume) an experiment sweep; one JSONL record per finished episode",
        description="Run a sweep definition (a preset name or a .toml/.json file). Re-running the "
                    "same command resumes: recorded episodes are skipped; a results file of another "
                    "sweep is refused.")
    from .spec import PRESETS, TANH_KINDS

    p.add_argument("sweep", help=f"a named sweep ({', '.join(PRESETS)}) or a sweep file (.toml/.json)")
    p.add_argument("--results", type=Path, help="results JSONL (default: results/<name>.jsonl)")
    p.add_argument("--episodes", type=positive, help="override the episodes per configuration")
    p.add_argument("--policy", choices=("ppo", "ppo_untrained", "hold", "rule", "random"),
                   help="override the policy kind")
    p.add_argument("--checkpoint", help="override the PPO checkpoint (default: the shipped one)")
    p.add_argument("--tanh", choices=TANH_KINDS,
                   help="override the PPO network's activations (policy.tanh; 'exact' resumes results of "
                        "a release before the paper sweep's 'fast')")
    p.add_argument("--backend", choices=("local", "ray"), default="local")
    p.add_argument("--workers", type=positive, default=2, help="worker processes / Ray CPUs (default 2)")
    p.add_argument("--address", help="Ray cluster address (default: start a local instance); needs --backend ray")
    p.add_argument("--rows-per-chunk", dest="rows_per_chunk", type=positive, default=512,
                   help="batch rows per chunk (default 512)")
    p.add_argument("--threads", type=positive, default=1, help="torch threads per worker (default 1)")
    p.add_argument("--no-compile", dest="compile", action="store_false",
                   help="run the PPO network eagerly (no torch.compile)")
    p.add_argument("--max-chunks", dest="max_chunks", type=int_arg(0),
                   help="stop after this many chunks (0: open and check the results file, run nothing)")
    p.add_argument("--dry-run", dest="dry_run", action="store_true",
                   help="validate the sweep, print its size and the plan, run nothing")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--repair-header", dest="repair_header", action="store_true",
                   help="rebuild a damaged results header from this sweep's definition, keeping every "
                        "valid record (only if the records carry this sweep's fingerprint)")
    p.set_defaults(func=run_sweep_command)
    return p


def add_report_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:  # type: ignore[type-arg]
    """Register ``report`` on the ``uas-sep`` subcommand parser."""
    p = sub.add_parser("report", help="figures (PNG) and Table I (Markdown) from a results file")
    p.add_argument("results", type=Path, help="results JSONL written by 'uas-sep sweep'")
    p.add_argument("--out-dir", dest="out_dir", type=Path, default=Path("docs/figures"),
                   help="where to write fig_*.png, table1.md and summary.md (default docs/figures)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace files of an earlier report in --out-dir (default: refuse, writing nothing)")
    p.set_defaults(func=run_report_command)
    return p


def run_sweep_command(args: argparse.Namespace) -> int:
    """``uas-sep sweep``: validate, then run or resume; prints a one-line summary."""
    from uas_sep_env.baselines.ppo import CheckpointError

    from .spec import load_sweep
    from .sweep import run_sweep, sweep_fingerprint

    if args.address is not None and args.backend != "ray":
        raise ValueError(f"--address {args.address} is a Ray cluster address; it needs --backend ray")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    try:
        definition = load_sweep(sweep_source(args.sweep))
        changes: dict[str, object] = {}
        if args.episodes is not None:
            changes["episodes"] = args.episodes
        if args.policy is not None or args.checkpoint is not None or args.tanh is not None:
            policy = definition.to_dict()["policy"]
            if args.policy is not None:
                policy["kind"] = args.policy
                if args.policy not in ("ppo", "ppo_untrained"):
                    policy.pop("tanh", None)  # a baseline has no network activations
            if args.checkpoint is not None:
                policy["checkpoint"] = str(Path(args.checkpoint).resolve())
            if args.tanh is not None:
                policy["tanh"] = args.tanh
            changes["policy"] = policy
        if changes:
            definition = definition.with_overrides(**changes)
        sweep_fingerprint(definition)  # the policy checkpoint and scenario must be readable
    except (TypeError, ValueError, FileNotFoundError, CheckpointError) as exc:
        hint = (" (no trained checkpoint yet? try --policy ppo_untrained or --checkpoint PATH)"
                if isinstance(exc, FileNotFoundError) and "checkpoint" in str(exc).lower() + repr(exc) else "")
        sys.stderr.write(f"uas-sep sweep: error: invalid sweep: {' '.join(str(exc).split())}{hint}\n")
        return 2
    results = args.results or Path("results") / f"{definition.name}.jsonl"
    configs = definition.configurations()
    sys.stdout.write(f"sweep {definition.name!r}: {len(configs)} configurations x {definition.episodes} "
                     f"episodes = {definition.total_episodes} episodes; policy {definition.policy.kind}"
                     f"{' (fast tanh)' if definition.policy.tanh == 'fast' else ''}; "
                     f"results {results}\n")
    if args.dry_run:  # sized arithmetically: the work units are not built
        sys.stdout.write(f"{planned_chunks(definition, args.rows_per_chunk, args.workers)} chunks of <= "
                         f"{args.rows_per_chunk} rows\n")
        return 0
    def terminate(signum: int, frame: object) -> None:  # SIGTERM: stop like Ctrl-C (workers too)
        raise KeyboardInterrupt(f"signal {signum}")

    signal.signal(signal.SIGTERM, terminate)
    try:
        summary = run_sweep(definition, results, backend=args.backend, workers=args.workers,
                            rows_per_chunk=args.rows_per_chunk, address=args.address,
                            compile_policy=args.compile, threads_per_worker=args.threads,
                            progress=not args.quiet, max_chunks=args.max_chunks,
                            repair_header=args.repair_header)
    except KeyboardInterrupt:
        sys.stderr.write(f"uas-sep sweep: interrupted; finished episodes are in {results}; "
                         "run the same command to resume\n")
        return 130
    sys.stdout.write(summary.describe() + "\n")
    return 0


def run_report_command(args: argparse.Namespace) -> int:
    """``uas-sep report``: write the figures and tables; prints Table I."""
    from .report import write_report

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    from uas_sep_env.files import staged_directory

    with staged_directory(args.out_dir, "--out-dir", args.overwrite) as stage:
        names = [path.relative_to(stage) for path in write_report(args.results, stage)]
    written = [args.out_dir / name for name in names]
    for path in written:
        sys.stdout.write(f"wrote {path}\n")
    table = args.out_dir / "table1.md"
    if table.is_file():
        sys.stdout.write("\n" + table.read_text())
    return 0


def add_compare_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:  # type: ignore[type-arg]
    """Register ``compare`` on the ``uas-sep`` subcommand parser."""
    p = sub.add_parser("compare", help="compare two results files record by record (exit status 1 if they differ)",
                       description="Match the records of two results files by (configuration, episode) and "
                                   "compare every field exactly; where records differ, give each affected "
                                   "configuration's paired 95 %% intervals of B - A.")
    p.add_argument("a", type=Path, help="results file A (.jsonl or .jsonl.gz), e.g. the archived run")
    p.add_argument("b", type=Path, help="results file B, e.g. a rerun")
    p.add_argument("--shown", type=int, default=10, help="differing records and intervals listed (default 10)")
    p.add_argument("--slice", dest="slice", action="store_true",
                   help="B is a slice of A (e.g. a few episodes rerun): records only in A are no difference")
    p.set_defaults(func=run_compare_command)
    return p


def run_compare_command(args: argparse.Namespace) -> int:
    """``uas-sep compare``: print the comparison; 0 when both files hold the same records."""
    from .compare import compare_results

    result = compare_results(args.a, args.b)
    sys.stdout.write(result.describe(args.shown) + "\n")
    same = not (result.differing or result.only_b) if args.slice else result.same
    return 0 if same else 1


def add_study_parser(sub: argparse._SubParsersAction,  # type: ignore[type-arg]
                     int_arg: Callable[..., Callable[[str], int]]) -> argparse.ArgumentParser:
    """Register ``study`` on the ``uas-sep`` subcommand parser (``int_arg`` as for
    :func:`add_sweep_parser`)."""
    from .studies import STUDIES

    p = sub.add_parser("study", help="run (or resume) a study beyond the paper, or write its report",
                       description="Studies: " + "; ".join(f"{e.name}: {e.description}" for e in STUDIES.values()))
    p.add_argument("name", choices=sorted(STUDIES))
    p.add_argument("--results", type=Path, help="results JSONL (default results/<sweep>.jsonl for the sweep "
                   "studies predictive and robust, else results/study_<name>.jsonl)")
    p.add_argument("--episodes", type=int_arg(1), help="episodes per setting (default: the study's, 100)")
    p.add_argument("--workers", type=int_arg(1, 64), default=2)
    p.add_argument("--threads", type=int_arg(1, 64), default=1)
    p.add_argument("--report", action="store_true", help="write the report from the results (run nothing)")
    p.add_argument("--out-dir", dest="out_dir", type=Path, default=Path("docs/figures"),
                   help="where --report writes (default docs/figures)")
    p.add_argument("--overwrite", action="store_true",
                   help="with --report: replace files of an earlier report in --out-dir (default: refuse)")
    p.set_defaults(func=run_study_command)
    return p


def run_study_command(args: argparse.Namespace) -> int:
    """``uas-sep study``: run/resume a study, or write its report."""
    from .studies import STUDIES, default_results, report
    from .study import run_study

    results = args.results or default_results(args.name)
    if results.is_dir():
        raise ValueError(f"--results {results} is a directory")
    if args.report:
        from uas_sep_env.files import staged_directory

        with staged_directory(args.out_dir, "--out-dir", args.overwrite) as stage:
            names = [path.relative_to(stage) for path in report(args.name, results, stage, args.episodes)]
        for name in names:
            sys.stdout.write(f"wrote {args.out_dir / name}\n")
        return 0
    if args.overwrite:
        raise ValueError("--overwrite applies to --report's files; a study run resumes its results file")
    entry = STUDIES[args.name]
    if entry.sweep is not None:
        from .spec import load_sweep
        from .sweep import run_sweep

        definition = load_sweep(entry.sweep)
        if args.episodes is not None:
            definition = definition.with_overrides(episodes=args.episodes)
        summary = run_sweep(definition, results, workers=args.workers, threads_per_worker=args.threads)
        sys.stdout.write(summary.describe() + f"\nresults in {results}; report: uas-sep study {args.name} --report\n")
        return 0
    assert entry.build is not None
    study = entry.build()
    if args.episodes is not None:
        study = study.with_episodes(args.episodes)
    run_study(study, results, workers=args.workers, threads=args.threads,
              progress=lambda line: sys.stdout.write(line + "\n"))
    sys.stdout.write(f"results in {results}; report: uas-sep study {args.name} --report\n")
    return 0
