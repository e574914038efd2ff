"""The ``uas-sep trace`` command: encounter forensics of every NMAC under a policy and stack."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from uas_sep_env.baselines.registry import make_policy, policy_names
from uas_sep_env.envs._build import make_airspace

from .cli import TRUST_PICKLE_HELP, add_stack_arguments, stack_from_args
from .forensics import trace

__all__ = ["add_trace_parser", "run_trace_command"]


def add_trace_parser(sub: argparse._SubParsersAction, int_arg, float_arg, seed_arg) -> None:  # type: ignore[no-untyped-def]
    """Register ``trace`` on the ``uas-sep`` subcommand parser."""
    t = sub.add_parser(
        "trace", help="encounter forensics: the window before every NMAC, its geometry and filter involvement, "
                      "and counterfactual replays with the pair exempt from the action filter",
        description="Fly POLICY on seeded episodes under the stack; for every NMAC keep the last --window-s "
                    "seconds of both aircraft, classify it (crossing/merge/in-trail/head-on; lockstep/"
                    "infeasible/vetoed/none) and, with an action filter, replay the episode with both, the "
                    "first or the second aircraft flying the policy's codes for the last --replay-s seconds.")
    t.add_argument("--policy", default="ppo", help=f"as for evaluate ({', '.join(policy_names())}, a file, or "
                                                   "module:attribute); must be deterministic for the replays")
    t.add_argument("--episodes", type=int_arg(1), default=10)
    t.add_argument("--seed", type=seed_arg, default=0)
    t.add_argument("--num-envs", dest="num_envs", type=int_arg(1), default=25)
    t.add_argument("--scenario", type=Path, help=".toml/.json scenario (default: the default one)")
    add_stack_arguments(t, float_arg)
    t.add_argument("--window-s", dest="window_s", type=int_arg(2, 600), default=60,
                   help="seconds kept before each NMAC (default 60)")
    t.add_argument("--replay-s", dest="replay_s", type=int_arg(1, 599), default=30,
                   help="seconds of exemption in the replays, below --window-s (default 30)")
    t.add_argument("--no-replay", dest="replays", action="store_false", help="skip the counterfactual replays")
    t.add_argument("--json", type=Path, help="write the summary and every incident here")
    t.add_argument("--windows", action="store_true", help="include every window's frames in --json")
    t.add_argument("--threads", type=int_arg(1), default=1)
    t.add_argument("--trust-pickle", dest="trust_pickle", action="store_true", help=TRUST_PICKLE_HELP)
    t.set_defaults(func=run_trace_command)


def run_trace_command(args: argparse.Namespace) -> int:
    """Run ``uas-sep trace`` with parsed arguments; prints the class table to stdout."""
    if args.replay_s >= args.window_s:
        raise ValueError(f"--replay-s ({args.replay_s}) must be below --window-s ({args.window_s})")
    if args.json is not None and Path(args.json).is_dir():
        raise ValueError(f"--json {args.json} is a directory; give a file path")
    torch.set_num_threads(args.threads)
    stack = stack_from_args(args)
    layout = make_airspace(args.scenario, 1, 750.0, 8, None, "cpu").layout
    policy = make_policy(args.policy, layout, seed=args.seed, sample=False, trust_pickle=args.trust_pickle)
    report = trace(policy, stack.transforms(), episodes=args.episodes, seed=args.seed, window_s=args.window_s,
                   replay_s=args.replay_s, replays=args.replays, num_envs=args.num_envs, scenario=args.scenario,
                   label=f"{args.policy}, {stack.label()}")
    sys.stdout.write(report.format() + "\n")
    if args.json is not None:
        report.write_json(args.json, windows=args.windows)
        sys.stdout.write(f"wrote {args.json}\n")
    return 0

