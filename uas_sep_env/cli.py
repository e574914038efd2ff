"""The ``uas-sep`` command line: ``uas-sep demo`` and the subcommands other modules add."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

__all__ = ["main"]


def _demo(args: argparse.Namespace) -> int:
    from uas_sep_env.demo import run_demo

    run_demo(episodes=args.episodes, seed=args.seed, policy=args.policy, out=args.out)
    return 0


_TRAIN_FLAGS = ("seed", "num_envs", "rollout_steps", "iterations", "max_wall_time_s",
                "num_threads", "out_dir", "degradation_r", "degradation_model", "eval_every",
                "final_eval_episodes", "nmac_entry_penalty", "init_checkpoint")
"""``uas-sep train`` flags that set the TrainConfig field of the same name."""


def train_config_values(args: argparse.Namespace) -> dict[str, object]:
    """TrainConfig fields from ``--config`` (a JSON file), overridden by the flags given."""
    import json

    values = json.loads(args.config.read_text()) if args.config else {}
    for key in _TRAIN_FLAGS:
        value = getattr(args, key)
        if value is not None:
            values[key] = value
    return values


def _train(args: argparse.Namespace) -> int:
    import logging

    from uas_sep_env.training import TrainConfig, train

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    values = train_config_values(args)
    result = train(TrainConfig.from_dict(values))
    logging.getLogger("uas_sep_env.cli").info(
        "trained %d iterations (%d frames) in %.0f s; outputs in %s", result.iterations,
        result.frames, result.wall_time_s, result.out_dir)
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from uas_sep_env.evaluation.cli import run_evaluate_command

    return run_evaluate_command(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="uas-sep", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="fly a non-learned policy on the default scenario, "
                                       "print NMAC statistics and write a picture")
    demo.add_argument("--episodes", type=int, default=3)
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--policy", choices=("hold", "random"), default="hold")
    demo.add_argument("--out", default="outputs/demo.png")
    demo.set_defaults(func=_demo)
    from pathlib import Path

    tr = sub.add_parser("train", help="train the shared attention policy with TorchRL PPO")
    tr.add_argument("--config", type=Path, help="JSON file of TrainConfig fields")
    tr.add_argument("--seed", type=int)
    tr.add_argument("--num-envs", dest="num_envs", type=int)
    tr.add_argument("--rollout-steps", dest="rollout_steps", type=int)
    tr.add_argument("--iterations", type=int)
    tr.add_argument("--max-wall-time-s", dest="max_wall_time_s", type=float)
    tr.add_argument("--num-threads", dest="num_threads", type=int)
    tr.add_argument("--eval-every", dest="eval_every", type=int)
    tr.add_argument("--final-eval-episodes", dest="final_eval_episodes", type=int)
    tr.add_argument("--degradation-r", dest="degradation_r", type=float,
                    help="train under GNSS degradation of this intensity R (default: nominal)")
    tr.add_argument("--degradation-model", dest="degradation_model",
                    choices=("deterministic", "probabilistic", "uniform"))
    tr.add_argument("--nmac-entry-penalty", dest="nmac_entry_penalty", type=float,
                    help="one-off reward penalty when an NMAC begins (default 30)")
    tr.add_argument("--init-checkpoint", dest="init_checkpoint",
                    help="warm-start actor and critic from this checkpoint")
    tr.add_argument("--out-dir", dest="out_dir")
    tr.set_defaults(func=_train)
    ev = sub.add_parser("evaluate", help="evaluate a policy on seeded episodes of a scenario")
    ev.add_argument("--policy", choices=("ppo", "hold", "random", "rule", "benchmarl"), default="ppo")
    ev.add_argument("--checkpoint", type=Path,
                    help="PPO checkpoint or BenchMARL export (default: the shipped one)")
    ev.add_argument("--sample", action="store_true", help="sample PPO actions (default: argmax)")
    ev.add_argument("--episodes", type=int, default=100)
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--num-envs", dest="num_envs", type=int, default=50)
    ev.add_argument("--scenario", type=Path, help=".toml/.json scenario (default: the default one)")
    ev.add_argument("--degradation-r", dest="degradation_r", type=float,
                    help="evaluate under GNSSDegradationTransform(R) (uas_sep_env.filters)")
    ev.add_argument("--degradation-model", dest="degradation_model", default="deterministic",
                    choices=("deterministic", "probabilistic", "uniform"))
    ev.add_argument("--csv", type=Path, help="write per-episode records here")
    ev.add_argument("--threads", type=int, default=1)
    ev.set_defaults(func=_evaluate)
    # Other issues register subcommands here (sweep, report).
    from uas_sep_env.experiments.cli import add_report_parser, add_sweep_parser

    add_sweep_parser(sub)
    add_report_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
