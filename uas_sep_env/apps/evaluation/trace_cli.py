"""The ``uas-sep trace`` command: encounter forensics of every NMAC under a policy and stack."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from uas_sep_env.adapters.envs._build import make_airspace
from uas_sep_env.baselines.registry import make_policy
from uas_sep_env.files import check_output

from .cli import add_overwrite_argument, add_policy_arguments, add_trust_pickle_argument
from .forensics import trace
from .stack_flags import add_stack_arguments, stack_from_args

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
    add_policy_arguments(t, sample=False)  # the replays need a deterministic policy
    t.add_argument("--episodes", type=int_arg(1), default=10)
    t.add_argument("--seed", type=seed_arg, default=0)
    t.add_argument("--num-envs", dest="num_envs", type=int_arg(1), default=25)
    t.add_argument("--scenario", type=Path, help=".toml/.json scenario (default: the default one)")
    add_stack_arguments(t, float_arg)
    t.add_argument("--window-s", dest="window_s", type=int_arg(2, 600), default=60,
                   help="seconds kept before each NMAC (default 60)")
    t.add_argument("--replay-s", dest="replay_s", type=int_arg(1, 599),
                   help="seconds of exemption in the replays, below --window-s (default 30); not with --no-replay")
    t.add_argument("--no-replay", dest="replays", action="store_false", help="skip the counterfactual replays")
    t.add_argument("--json", type=Path, help="write the summary and every incident here")
    t.add_argument("--windows", action="store_true", help="include every window's frames in --json (needs --json)")
    t.add_argument("--threads", type=int_arg(1), default=1)
    add_overwrite_argument(t)
    add_trust_pickle_argument(t)
    t.set_defaults(func=run_trace_command)


def run_trace_command(args: argparse.Namespace) -> int:
    """Run ``uas-sep trace`` with parsed arguments; prints the class table to stdout."""
    if args.replay_s is not None and not args.replays:
        raise ValueError("--replay-s sets the replays' exemption; it has no effect with --no-replay")
    replay_s = 30 if args.replay_s is None else args.replay_s
    if replay_s >= args.window_s:
        raise ValueError(f"--replay-s ({replay_s}) must be below --window-s ({args.window_s})")
    if args.windows and args.json is None:
        raise ValueError("--windows adds the windows' frames to --json; give --json PATH")
    if args.json is not None:
        check_output(args.json, "--json", args.overwrite)
    torch.set_num_threads(args.threads)
    stack = stack_from_args(args)
    layout = make_airspace(args.scenario, 1, 750.0, 8, None, "cpu").layout
    name = args.policy or "ppo"
    policy = make_policy(name, layout, seed=args.seed, sample=False, trust_pickle=args.trust_pickle)
    report = trace(policy, stack.transforms(), episodes=args.episodes, seed=args.seed, window_s=args.window_s,
                   replay_s=replay_s, replays=args.replays, num_envs=args.num_envs, scenario=args.scenario,
                   label=f"{name}, {stack.label()}")
    sys.stdout.write(report.format() + "\n")
    if args.json is not None:
        report.write_json(args.json, windows=args.windows, overwrite=args.overwrite)
        sys.stdout.write(f"wrote {args.json}\n")
    return 0

