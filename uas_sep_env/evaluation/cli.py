"""The ``uas-sep evaluate`` command: any policy, any threat model and filter, seeded episodes."""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import torch

from uas_sep_env.baselines.registry import make_policy, policy_names
from uas_sep_env.envs._build import make_airspace
from uas_sep_env.evaluation.evaluate import evaluate
from uas_sep_env.files import json_safe
from uas_sep_env.stages import stage_names
from uas_sep_env.stages.stack import NO_FILTER, StageStack

__all__ = ["add_stack_arguments", "stack_from_args", "run_evaluate_command", "add_evaluate_parser"]

_OLD_MODELS = {"deterministic": "adversarial", "probabilistic": "contamination"}


TRUST_PICKLE_HELP = ("load a .zip policy with Stable-Baselines3's own loader, which runs the pickles the file "
                     "holds (a .zip is a pickle container): only for files you made; by default a .zip is read "
                     "as tensors and plain fields, and one that needs unpickling is refused")
"""The help of ``--trust-pickle`` (evaluate, benchmark, render, trace)."""


def add_stack_arguments(parser: argparse.ArgumentParser, float_arg) -> None:  # type: ignore[no-untyped-def]
    """The threat-and-filter flags shared by ``evaluate``, ``render`` and ``demo``."""
    parser.add_argument("--threat", default="adversarial",
                        help=f"threat model (registered: {', '.join(stage_names('threat'))}); used when "
                             "--degradation-r is given")
    parser.add_argument("--degradation-r", dest="degradation_r", type=float_arg(0.0, 1.0),
                        help="GNSS degradation intensity R in [0, 1] (default: nominal observations)")
    parser.add_argument("--degradation-model", dest="degradation_model",
                        help="deprecated spelling of --threat (deterministic, probabilistic, uniform)")
    filters = (NO_FILTER, *stage_names("observation_filter"), *stage_names("action_filter"))
    parser.add_argument("--filter", default=NO_FILTER,
                        help=f"runtime safety filter (registered: {', '.join(filters)}; default none); join an "
                             "observation and an action filter with '+', e.g. observation+predictive")
    parser.add_argument("--r-max", dest="r_max", type=float_arg(0.0, 1.0), default=0.7,
                        help="the filter's assumed degradation bound R_max (default 0.7)")
    parser.add_argument("--alpha", type=float_arg(0.0, 3600.0, low_open=True), default=5.0,
                        help="barrier weight alpha in s (default 5)")
    parser.add_argument("--gamma", type=float_arg(0.0, 1.0, low_open=True), default=0.2,
                        help="DT-CBF decay rate gamma in (0, 1) (action filter; default 0.2)")
    parser.add_argument("--solver", choices=("paper", "exact"), default="paper",
                        help="worst-case solver of the filters (default paper)")


def stack_from_args(args: argparse.Namespace) -> StageStack:
    """The :class:`StageStack` the flags describe (validated: unknown names list the choices)."""
    threat = args.threat
    if args.degradation_model is not None:
        warnings.warn("--degradation-model is deprecated; use --threat", DeprecationWarning, stacklevel=2)
        threat = _OLD_MODELS.get(args.degradation_model, args.degradation_model)
    params: dict[str, object] = {}
    if args.filter != NO_FILTER:
        params = {"alpha_s": args.alpha, "solver": args.solver}
        params["gamma"] = args.gamma
    return StageStack(threat=threat if args.degradation_r is not None else None,
                      R=args.degradation_r or 0.0, filter=args.filter, R_max=args.r_max,
                      filter_params={k: v for k, v in params.items() if k in _init_parameters(args.filter)})


def _init_parameters(name: str) -> set[str]:
    import inspect

    from uas_sep_env.stages import stage_class
    from uas_sep_env.stages.stack import split_filter

    return {p for part in split_filter(name) for p in inspect.signature(stage_class(part).__init__).parameters}


def add_evaluate_parser(sub: argparse._SubParsersAction, int_arg, float_arg, seed_arg) -> None:  # type: ignore[no-untyped-def]
    """Register ``evaluate`` on the ``uas-sep`` subcommand parser."""
    positive = int_arg(1)
    ev = sub.add_parser(
        "evaluate", help="evaluate any policy under any threat model and filter on seeded episodes",
        description="Fly POLICY on seeded episodes (episode i flies the traffic of seed + i) and print "
                    "NMAC/episode, separation, completion, delay, cost and filter rates (mean +/- SE).")
    ev.add_argument("--policy", default="ppo",
                    help=f"a registered name ({', '.join(policy_names())}), a .pt PPO checkpoint, a .zip "
                         "Stable-Baselines3 model, or module:attribute (default ppo)")
    ev.add_argument("--checkpoint", type=Path, help="PPO checkpoint (same as --policy PATH.pt); with --policy "
                                                    "benchmarl, a BenchMARL export (uas_sep_env.benchmarl)")
    ev.add_argument("--sample", action="store_true", help="sample stochastic policies (default: argmax)")
    ev.add_argument("--episodes", type=positive, default=100)
    ev.add_argument("--seed", type=seed_arg, default=0)
    ev.add_argument("--num-envs", dest="num_envs", type=positive, default=50)
    ev.add_argument("--scenario", type=Path, help=".toml/.json scenario (default: the default one)")
    add_stack_arguments(ev, float_arg)
    ev.add_argument("--csv", type=Path, help="write per-episode records here")
    ev.add_argument("--json", type=Path, help="write the summary (mean, SE per metric) here")
    ev.add_argument("--threads", type=positive, default=1)
    ev.add_argument("--trust-pickle", dest="trust_pickle", action="store_true", help=TRUST_PICKLE_HELP)


def run_evaluate_command(args: argparse.Namespace) -> int:
    """Run ``uas-sep evaluate`` with parsed arguments; prints the summary to stdout.

    Raises:
        ValueError / TypeError / OSError: bad arguments or input files (the ``uas-sep``
            entry point prints them as one line and exits with status 2); checked before
            any episode runs.
    """
    for flag in ("csv", "json"):
        path = getattr(args, flag)
        if path is not None and Path(path).is_dir():
            raise ValueError(f"--{flag} {path} is a directory; give a file path")
    torch.set_num_threads(args.threads)
    stack = stack_from_args(args)
    layout = make_airspace(args.scenario, 1, 750.0, 8, None, "cpu").layout
    if args.checkpoint is not None and args.policy == "benchmarl":  # a BenchMARL export
        from uas_sep_env.benchmarl import BenchMARLPolicy

        policy = BenchMARLPolicy.load(args.checkpoint, layout=layout)
        spec = str(getattr(policy, "name", args.checkpoint))
    elif args.checkpoint is not None:  # explicitly a PPO checkpoint, whatever its file name
        from uas_sep_env.baselines.ppo import PPOPolicy

        spec = str(args.checkpoint)
        policy = PPOPolicy.load(args.checkpoint, layout=layout, deterministic=not args.sample, seed=args.seed)
    else:
        spec = args.policy
        policy = make_policy(spec, layout, seed=args.seed, sample=args.sample, trust_pickle=args.trust_pickle)
    result = evaluate(policy, episodes=args.episodes, seed=args.seed, transforms=stack.transforms(),
                      num_envs=args.num_envs, scenario=args.scenario, name=spec, progress=False)
    sys.stdout.write(f"{stack.label()}\n" + result.format_summary() + "\n")
    if args.csv is not None:
        result.to_csv(args.csv)
    if args.json is not None:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        summary = {k: {"mean": m, "se": se} for k, (m, se) in result.summary().items()}
        payload = {"policy": spec, "setting": stack.label(), "episodes": args.episodes, "seed": args.seed,
                   "summary": summary}
        Path(args.json).write_text(json.dumps(json_safe(payload), indent=2, allow_nan=False) + "\n")
    return 0


def add_benchmark_parser(sub: argparse._SubParsersAction, int_arg, seed_arg) -> None:  # type: ignore[no-untyped-def]
    """Register ``benchmark`` on the ``uas-sep`` subcommand parser."""
    positive = int_arg(1)
    b = sub.add_parser(
        "benchmark", help="the leaderboard protocol: nominal and adversarial R in {0.25..1}, each with no "
                          "filter, the observation filter and the CBF filter (R_max 0.7); paired seeds",
        description="Fly POLICY under the fixed leaderboard protocol (uas_sep_env.evaluation.benchmark), print "
                    "its leaderboard row and write every condition to JSON.")
    b.add_argument("policy", nargs="?", help=f"a registered name ({', '.join(policy_names())}), a .pt / .zip "
                                             "file, or module:attribute")
    b.add_argument("--from-sweep", dest="from_sweep", type=Path,
                   help="read the conditions from this sweep's results (the paper sweep holds them all for the "
                        "shipped PPO) instead of flying POLICY")
    b.add_argument("--table", nargs="+", type=Path, metavar="JSON",
                   help="print the leaderboard table of these benchmark JSON files and exit")
    b.add_argument("--quick", action="store_true", help="10 episodes per condition instead of 100")
    b.add_argument("--episodes", type=positive, help="episodes per condition (overrides --quick)")
    b.add_argument("--seed", type=seed_arg, default=0)
    b.add_argument("--name", help="the name on the leaderboard (default: the policy argument)")
    b.add_argument("--json", type=Path, help="where to write the result (default outputs/benchmark/<name>.json)")
    b.add_argument("--num-envs", dest="num_envs", type=positive, default=400,
                   help="rows stepped together (conditions differing only in R share a batch)")
    b.add_argument("--scenario", type=Path, help=".toml/.json scenario (default: the default one, as on the "
                                                 "leaderboard)")
    b.add_argument("--threads", type=positive, default=1)
    b.add_argument("--sample", action="store_true", help="sample stochastic policies (default: argmax)")
    b.add_argument("--trust-pickle", dest="trust_pickle", action="store_true", help=TRUST_PICKLE_HELP)
    b.set_defaults(func=run_benchmark_command)


def run_benchmark_command(args: argparse.Namespace) -> int:
    """Run ``uas-sep benchmark``: prints one line per condition and the leaderboard row."""
    import re

    from uas_sep_env.evaluation.benchmark import Protocol, markdown_rows, run_benchmark

    if args.table:
        from uas_sep_env.evaluation.benchmark import rows_from_json

        sys.stdout.write(markdown_rows(rows_from_json(args.table)) + "\n")
        return 0
    if args.policy is None:
        raise ValueError("give POLICY (or --table JSON ...)")
    episodes = args.episodes or (10 if args.quick else 100)
    if args.seed + episodes - 1 > 2**32 - 1:
        raise ValueError(f"seed + episodes - 1 = {args.seed + episodes - 1} exceeds 2**32 - 1")
    name = args.name or args.policy
    out = args.json or Path("outputs") / "benchmark" / (re.sub(r"[^A-Za-z0-9._-]+", "_", name) + ".json")
    if Path(out).is_dir():
        raise ValueError(f"--json {out} is a directory; give a file path")
    torch.set_num_threads(args.threads)
    protocol = Protocol(episodes=episodes, seed=args.seed)
    if args.from_sweep is not None:
        from uas_sep_env.evaluation.benchmark import benchmark_from_sweep

        if args.seed != 0 or args.scenario is not None:
            raise ValueError("--from-sweep reads the sweep's own seeds and scenario; drop --seed / --scenario")
        result = benchmark_from_sweep(args.from_sweep, name, protocol)
    else:
        layout = make_airspace(args.scenario, 1, 750.0, 8, None, "cpu").layout
        policy = make_policy(args.policy, layout, seed=args.seed, sample=args.sample,
                             trust_pickle=args.trust_pickle)
        result = run_benchmark(policy, name, protocol, num_envs=args.num_envs, scenario=args.scenario,
                               progress=lambda line: sys.stdout.write(line + "\n"))
    sys.stdout.write("\n" + markdown_rows([result.row()]) + "\n")
    path = result.write_json(out)
    sys.stdout.write(f"\n{len(protocol.conditions())} conditions x {episodes} episodes in {result.wall_s:.0f} s; "
                     f"wrote {path}\n")
    return 0


def _point(text: str) -> tuple[float, float]:
    import math

    try:
        east, north = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be east,north in m, got {text!r}") from None
    if not (math.isfinite(east) and math.isfinite(north)):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return east, north


def add_render_parser(sub: argparse._SubParsersAction, int_arg, float_arg, seed_arg) -> None:  # type: ignore[no-untyped-def]
    """Register ``render`` on the ``uas-sep`` subcommand parser."""
    r = sub.add_parser(
        "render", help="write an animation (GIF, and MP4 where ffmpeg exists) of one episode under a policy and "
                       "a threat/filter stack: truth, what the policy saw, worst-case boxes, overrides, NMACs")
    r.add_argument("--policy", default="ppo", help=f"as for evaluate ({', '.join(policy_names())}, a file, or "
                                                   "module:attribute)")
    r.add_argument("--seed", type=seed_arg, default=0, help="the traffic seed")
    r.add_argument("--scenario", type=Path, help=".toml/.json scenario (default: the default one)")
    add_stack_arguments(r, float_arg)
    r.add_argument("--every", type=int_arg(1, 600), default=5, help="seconds between frames (default 5)")
    r.add_argument("--steps", type=int_arg(1), help="stop after this many seconds (default: the episode's end)")
    r.add_argument("--fps", type=int_arg(1, 60), default=8)
    r.add_argument("--window-m", dest="window_m", type=float_arg(100.0, 1e6),
                   help="zoom on a square this wide (m) around --center (default: the whole map)")
    r.add_argument("--center", type=_point, default=(0.0, 0.0), help="east,north of the zoom window (m)")
    r.add_argument("--out", type=Path, default=Path("outputs/episode.gif"))
    r.add_argument("--no-mp4", dest="mp4", action="store_false", help="GIF only")
    r.add_argument("--trust-pickle", dest="trust_pickle", action="store_true", help=TRUST_PICKLE_HELP)
    r.set_defaults(func=run_render_command)


def run_render_command(args: argparse.Namespace) -> int:
    """Run ``uas-sep render``: fly one episode, write the animation."""
    from uas_sep_env.animation import record_episode, write_animation
    from uas_sep_env.envs._build import resolve_scenario
    from uas_sep_env.render import require_matplotlib

    require_matplotlib()
    if Path(args.out).is_dir():
        raise ValueError(f"--out {args.out} is a directory; give a .gif file path")
    torch.set_num_threads(1)
    stack = stack_from_args(args)
    scenario = resolve_scenario(args.scenario)
    layout = make_airspace(scenario, 1, 750.0, 8, None, "cpu").layout
    policy = make_policy(args.policy, layout, seed=args.seed, trust_pickle=args.trust_pickle)
    frames, record = record_episode(policy, stack, seed=args.seed, scenario=scenario, every_s=args.every,
                                    max_steps=args.steps)
    box = stack.R_max * stack.bounds.kappa_pos_m if stack.filter != NO_FILTER else 0.0
    window = None if args.window_m is None else (*args.center, args.window_m)
    written = write_animation(frames, scenario, args.out, box_m=box, title=f"{args.policy}: {stack.label()}",
                              fps=args.fps, mp4=args.mp4, window=window)
    if record is not None:
        sys.stdout.write(f"episode (seed {args.seed}): NMAC {record.nmac_count}, mean min separation "
                         f"{record.mean_min_separation_m:.0f} m, delay {100 * record.mean_delay_fraction:+.1f} %\n")
    for path in written:
        sys.stdout.write(f"wrote {path} ({len(frames)} frames)\n")
    return 0
