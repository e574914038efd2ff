"""The ``uas-sep`` command line: ``uas-sep demo`` and the subcommands other modules add.

Bad input never ends in a traceback: a flag out of range (checked by the ``type=`` functions
:func:`int_arg` / :func:`float_arg`), an unreadable or mismatched input file, a results file
that is locked, of another sweep or not a regular file, ... print one line
``uas-sep <command>: error: <what, the value and the allowed range>`` on stderr and exit with
status 2. Set ``UAS_SEP_TRACEBACK=1`` to get the traceback instead.

No command replaces a file unasked: an output (``--json``, ``--csv``, ``--out``, a report's
files) that exists is refused before anything runs unless ``--overwrite`` is given, and every
output is written to a temporary file in the same folder and renamed into place.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NoReturn

from uas_sep_env.validation import MAX_SEED, check_int

__all__ = ["main", "build_parser", "int_arg", "float_arg", "UsageError", "SEED"]


class UsageError(Exception):
    """A command line that does not parse (raised by the parser instead of printing usage)."""

    def __init__(self, prog: str, message: str) -> None:
        super().__init__(message)
        self.prog = prog
        self.message = message


class _Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line (``prog: error: message``), not a usage block."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(self.prog, message)

    def parse_args(self, args: Sequence[str] | None = None,  # type: ignore[override]
                   namespace: argparse.Namespace | None = None) -> argparse.Namespace:
        parsed, extras = self.parse_known_args(args, namespace)
        if extras:  # name the subcommand they were given to
            command = getattr(parsed, "command", None)
            raise UsageError(f"{self.prog} {command}" if command else self.prog,
                             f"unrecognized arguments: {' '.join(extras)}")
        return parsed


def int_arg(low: int | None = None, high: int | None = None) -> Callable[[str], int]:
    """An ``argparse`` ``type=``: an int in ``[low, high]`` (``None``: unbounded)."""

    def parse(text: str) -> int:
        try:
            value = int(text, 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an int, got {text!r}") from None
        try:
            return check_int(value, "value", low, high)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc).removeprefix("value ")) from None

    parse.__name__ = "int"
    return parse


def float_arg(low: float, high: float = math.inf, low_open: bool = False) -> Callable[[str], float]:
    """An ``argparse`` ``type=``: a finite number in ``[low, high]`` (``(low, high]`` with
    ``low_open``); NaN and infinities are refused."""
    interval = f"{'(' if low_open else '['}{low:g}, {high:g}]"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number in {interval}, got {text!r}") from None
        if not (math.isfinite(value) and (value > low if low_open else value >= low) and value <= high):
            raise argparse.ArgumentTypeError(f"must be in {interval}, got {value:g}")
        return value

    parse.__name__ = "float"
    return parse


SEED = int_arg(0, MAX_SEED)
"""``type=`` of every ``--seed`` flag: an int in ``[0, 2**32 - 1]``."""


def _check_seeds(seed: int, episodes: int) -> None:
    if seed + episodes - 1 > MAX_SEED:
        raise ValueError(f"seed + episodes - 1 = {seed + episodes - 1} exceeds 2**32 - 1, the largest traffic seed")


def _demo(args: argparse.Namespace) -> int:
    from uas_sep_env.apps.demo import run_demo

    _check_seeds(args.seed, args.episodes)
    from uas_sep_env.files import check_output

    check_output(args.out, "--out", args.overwrite)
    import torch

    torch.set_num_threads(1)  # small batches: one thread is fastest, and kind to a shared machine
    run_demo(episodes=args.episodes, seed=args.seed, R=args.degradation_r, R_max=args.r_max, out=args.out,
             overwrite=args.overwrite)
    return 0


_TRAIN_FLAGS = ("seed", "num_envs", "rollout_steps", "iterations", "max_wall_time_s",
                "num_threads", "out_dir", "degradation_r", "degradation_model", "eval_every",
                "final_eval_episodes", "nmac_entry_penalty", "init_checkpoint", "learning_rate",
                "degradation_schedule", "degradation_r_start", "degradation_ramp_fraction",
                "degradation_row_fraction",
                "eval_episodes", "selection_r", "selection_degraded_weight", "confirm_candidates",
                "average_last", "confirm_episodes", "confirm_seed", "cost_limit", "lagrangian_lr",
                "lagrangian_multiplier_init", "lagrangian_upper_bound")
"""``uas-sep train`` flags that set the TrainConfig field of the same name."""


def train_config_values(args: argparse.Namespace) -> dict[str, object]:
    """TrainConfig fields from ``--recipe`` (a shipped recipe), overridden by ``--config`` (a
    JSON file), overridden by the flags given."""
    from uas_sep_env.apps.training.recipe import recipe_values
    from uas_sep_env.files import parse_table, read_text

    values: dict[str, object] = dict(recipe_values(args.recipe)) if args.recipe else {}
    if args.config:
        path = Path(args.config)
        values.update(parse_table(read_text(path, "--config"), path, "--config",
                                  "toml" if path.suffix == ".toml" else "json"))
    for key in _TRAIN_FLAGS:
        value = getattr(args, key)
        if value is not None:
            values[key] = tuple(value) if isinstance(value, list) else value
    return values


def _train(args: argparse.Namespace) -> int:
    import logging

    from uas_sep_env.apps.training import TrainConfig, train

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    values = train_config_values(args)
    result = train(TrainConfig.from_dict(values), overwrite=args.overwrite, resume=args.resume)
    logging.getLogger("uas_sep_env.apps.cli").info(
        "trained %d iterations (%d frames) in %.0f s; outputs in %s", result.iterations,
        result.frames, result.wall_time_s, result.out_dir)
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from uas_sep_env.apps.evaluation.cli import run_evaluate_command

    _check_seeds(args.seed, args.episodes)
    return run_evaluate_command(args)


def _add_demo_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    demo = sub.add_parser("demo", help="the main job in about a minute: the shipped PPO under the paper's "
                                       "GNSS adversary with and without the observation filter and the "
                                       "predictive action filter, hold speed as reference; prints NMAC figures "
                                       "and writes a picture")
    demo.add_argument("--episodes", type=int_arg(1), default=3, help="seeded episodes per setting (default 3)")
    demo.add_argument("--seed", type=SEED, default=0)
    demo.add_argument("--degradation-r", dest="degradation_r", type=float_arg(0.0, 1.0), default=0.75,
                      help="the adversary's intensity R (default 0.75)")
    demo.add_argument("--r-max", dest="r_max", type=float_arg(0.0, 1.0), default=0.7,
                      help="the filters' bound R_max (default 0.7)")
    demo.add_argument("--out", default="outputs/demo.png",
                      help="the picture (default outputs/demo.png; matplotlib picks the format by the suffix)")
    demo.add_argument("--overwrite", action="store_true", help="replace --out if it exists (default: refuse)")
    demo.set_defaults(func=_demo)


def _add_train_run_flags(tr: argparse.ArgumentParser) -> None:
    positive = int_arg(1)
    from uas_sep_env.apps.training.recipe import recipe_names

    tr.add_argument("--recipe", choices=recipe_names(),
                    help="start from this shipped recipe (uas_sep_env/apps/training/recipes/NAME.json; "
                         "fast15: PPO from scratch in 15 min on 2 CPU cores; "
                         "measured 0.05-0.79 NMAC/episode over 16 runs of 11 seeds, docs/baselines.md)")
    tr.add_argument("--config", type=Path, help="JSON file of TrainConfig fields (over --recipe)")
    tr.add_argument("--seed", type=SEED)
    tr.add_argument("--num-envs", dest="num_envs", type=positive)
    tr.add_argument("--rollout-steps", dest="rollout_steps", type=positive)
    tr.add_argument("--iterations", type=positive)
    tr.add_argument("--max-wall-time-s", dest="max_wall_time_s", type=float_arg(0.0, 1e9, low_open=True))
    tr.add_argument("--num-threads", dest="num_threads", type=positive)
    tr.add_argument("--eval-every", dest="eval_every", type=positive)
    tr.add_argument("--final-eval-episodes", dest="final_eval_episodes", type=int_arg(0))
    tr.add_argument("--learning-rate", dest="learning_rate", type=float_arg(0.0, 1.0, low_open=True))
    tr.add_argument("--nmac-entry-penalty", dest="nmac_entry_penalty", type=float_arg(0.0, 1e9),
                    help="one-off reward penalty when an NMAC begins (default 30)")
    tr.add_argument("--init-checkpoint", dest="init_checkpoint",
                    help="warm-start actor and critic from this checkpoint")
    tr.add_argument("--out-dir", dest="out_dir")
    existing = tr.add_mutually_exclusive_group()
    existing.add_argument("--overwrite", action="store_true",
                          help="the out-dir may hold a previous run: delete its outputs, start fresh")
    existing.add_argument("--resume", action="store_true",
                          help="continue the run in the out-dir from its last.pt")


def _add_train_degradation_flags(tr: argparse.ArgumentParser) -> None:
    from uas_sep_env.apps.training.config import TRAIN_THREATS
    from uas_sep_env.apps.training.schedule import SCHEDULES

    tr.add_argument("--degradation-r", dest="degradation_r", type=float_arg(0.0, 1.0),
                    help="train under GNSS degradation of this (final) intensity R (default: nominal)")
    tr.add_argument("--degradation-model", dest="degradation_model", choices=TRAIN_THREATS,
                    help="threat model when training under degradation (default contamination: "
                         "R-contamination; the paper's probabilistic/deterministic are accepted)")
    tr.add_argument("--degradation-schedule", dest="degradation_schedule", choices=SCHEDULES,
                    help="R over the run: constant, or linear from --degradation-r-start to "
                         "--degradation-r over --degradation-ramp-fraction of --iterations")
    tr.add_argument("--degradation-r-start", dest="degradation_r_start", type=float_arg(0.0, 1.0))
    tr.add_argument("--degradation-ramp-fraction", dest="degradation_ramp_fraction", type=float_arg(0.0, 1.0))
    tr.add_argument("--degradation-row-fraction", dest="degradation_row_fraction",
                    type=float_arg(0.0, 1.0, low_open=True),
                    help="share of the batch rows trained under degradation (the rest nominal)")


def _add_train_selection_flags(tr: argparse.ArgumentParser) -> None:
    positive = int_arg(1)
    tr.add_argument("--eval-episodes", dest="eval_episodes", type=positive,
                    help="episodes per condition of each periodic screen")
    tr.add_argument("--selection-r", dest="selection_r", type=float_arg(0.0, 1.0), nargs="*",
                    help="deterministic-adversary R values scored beside nominal (default 1.0 0.5 "
                         "under degradation, none otherwise)")
    tr.add_argument("--selection-degraded-weight", dest="selection_degraded_weight", type=float_arg(0.0, 1e9))
    tr.add_argument("--confirm-candidates", dest="confirm_candidates", type=int_arg(0),
                    help="best screened checkpoints re-evaluated at the end (0: best screen wins)")
    tr.add_argument("--average-last", dest="average_last", type=int_arg(2), nargs="*",
                    help="also confirm the weight average of the last K screened checkpoints, for each K "
                         "(none by default; the fast15 recipe: 4 8)")
    tr.add_argument("--confirm-episodes", dest="confirm_episodes", type=positive)
    tr.add_argument("--confirm-seed", dest="confirm_seed", type=SEED)


def _add_train_lagrangian_flags(tr: argparse.ArgumentParser) -> None:
    tr.add_argument("--cost-limit", dest="cost_limit", type=float_arg(0.0, 1e9),
                    help="train PPO-Lagrangian: keep the mean episode cost (team NMAC count under the "
                         "default cost) under this limit (default: plain PPO; docs/safe_rl.md)")
    tr.add_argument("--lagrangian-lr", dest="lagrangian_lr", type=float_arg(0.0, 1e9, low_open=True),
                    help="step of the Lagrange multiplier per unit of episode cost over the limit (default 0.05)")
    tr.add_argument("--lagrangian-multiplier-init", dest="lagrangian_multiplier_init", type=float_arg(0.0, 1e9),
                    help="initial Lagrange multiplier (default 0)")
    tr.add_argument("--lagrangian-upper-bound", dest="lagrangian_upper_bound", type=float_arg(0.0, 1e9),
                    help="largest Lagrange multiplier (default unbounded)")


def _add_train_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    tr = sub.add_parser("train", help="train the shared attention policy with TorchRL PPO")
    _add_train_run_flags(tr)
    _add_train_degradation_flags(tr)
    _add_train_selection_flags(tr)
    _add_train_lagrangian_flags(tr)
    tr.set_defaults(func=_train)


def build_parser() -> argparse.ArgumentParser:
    """The ``uas-sep`` parser: one subcommand per job, each registered by its module."""
    from uas_sep_env.apps.evaluation.cli import add_benchmark_parser, add_evaluate_parser, add_render_parser
    from uas_sep_env.apps.evaluation.trace_cli import add_trace_parser
    from uas_sep_env.apps.experiments.cli import (
        add_compare_parser,
        add_report_parser,
        add_study_parser,
        add_sweep_parser,
    )

    parser = _Parser(prog="uas-sep", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    _add_demo_parser(sub)
    _add_train_parser(sub)
    add_evaluate_parser(sub, int_arg, float_arg, SEED)
    sub.choices["evaluate"].set_defaults(func=_evaluate)
    add_benchmark_parser(sub, int_arg, SEED)
    add_render_parser(sub, int_arg, float_arg, SEED)
    add_trace_parser(sub, int_arg, float_arg, SEED)
    add_sweep_parser(sub, int_arg)
    add_report_parser(sub)
    add_compare_parser(sub)
    add_study_parser(sub, int_arg)
    return parser


def _fail(prog: str, message: str) -> int:
    text = " ".join(message.split()) or "failed"
    sys.stderr.write(f"{prog}: error: {text}\n")
    return 2


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``uas-sep``; returns the exit status (2 for bad input, with one line on stderr)."""
    try:
        args = build_parser().parse_args(argv)
    except UsageError as exc:
        return _fail(exc.prog, exc.message)
    prog = f"uas-sep {args.command}"
    try:
        return int(args.func(args))
    except (ValueError, TypeError, OSError, ImportError) as exc:  # CheckpointError, ResultsFileError, ...
        if os.environ.get("UAS_SEP_TRACEBACK"):
            raise
        return _fail(prog, str(exc) or type(exc).__name__)


if __name__ == "__main__":
    sys.exit(main())
