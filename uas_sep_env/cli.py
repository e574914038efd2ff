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
    # Other issues register subcommands here (train, evaluate, sweep, report).
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
