"""The ``uas-sep evaluate`` command: any policy, any threat model and filter, seeded episodes."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import torch

from uas_sep_env.adapters.envs._build import make_airspace
from uas_sep_env.apps.evaluation.evaluate import evaluate
from uas_sep_env.baselines.registry import make_policy, policy_names
from uas_sep_env.files import check_output, json_safe, write_text_atomic
from uas_sep_env.stages.stack import NO_FILTER

from .stack_flags import add_stack_arguments, stack_from_args

__all__ = ["add_stack_arguments", "stack_from_args", "run_evaluate_command", "add_evaluate_parser",
           "add_policy_arguments", "add_overwrite_argument", "add_trust_pickle_argument", "POLICY_HELP",
           "TRUST_PICKLE_HELP"]

POLICY_HELP = ("a registered name ({names}), a .pt PPO checkpoint (or a per-aircraft MLP export: .pt + .json, or "
               "a BenchMARL export), a .zip Stable-Baselines3 model, or "
               "module:attribute: a class or a function of only seed/sample is a factory called once with the "
               "seed=/sample= keywords it names; a Policy, TensorDictModule or nn.Module with in_keys gets the "
               "TensorDict; any other callable gets each airspace's UASSep-v0 observation dict "
               "{{observation: (N, F), active: (N,)}} as NumPy and returns N codes in {{0, 1, 2}} (and seed=/sample= "
               "at every call if it names them)")
"""``--help`` text of the policy argument (uas_sep_env.baselines.registry explains the rules)."""

TRUST_PICKLE_HELP = ("load a .zip policy with Stable-Baselines3's own loader, which runs the pickles the file "
                     "holds (a .zip is a pickle container): only for files you made; by default a .zip is read "
                     "as tensors and plain fields, and one that needs unpickling is refused")
"""The help of ``--trust-pickle`` (evaluate, benchmark, render, trace)."""


def add_trust_pickle_argument(parser: argparse.ArgumentParser) -> None:
    """``--trust-pickle``: a ``.zip`` policy may run its pickles (SB3's own loader)."""
    parser.add_argument("--trust-pickle", dest="trust_pickle", action="store_true", help=TRUST_PICKLE_HELP)


def add_policy_arguments(parser: argparse.ArgumentParser, *, sample: bool = True) -> None:
    """``--policy`` (and ``--sample``) with the module:attribute conventions in the help."""
    parser.add_argument("--policy", help=POLICY_HELP.format(names=", ".join(policy_names())) + " (default ppo)")
    if sample:
        parser.add_argument("--sample", action="store_true",
                            help="sample stochastic policies (default: argmax); reaches module:attribute "
                                 "policies as sample=True")


def add_overwrite_argument(parser: argparse.ArgumentParser) -> None:
    """``--overwrite``: an existing output file is refused (status 2) unless it is given."""
    parser.add_argument("--overwrite", action="store_true",
                        help="replace existing output files (default: refuse them, before anything runs)")

def add_evaluate_parser(sub: argparse._SubParsersAction, int_arg, float_arg, seed_arg) -> None:  # type: ignore[no-untyped-def]
    """Register ``evaluate`` on the ``uas-sep`` subcommand parser."""
    positive = int_arg(1)
    ev = sub.add_parser(
        "evaluate", help="evaluate any policy under any threat model and filter on seeded episodes",
        description="Fly POLICY on seeded episodes (episode i flies the traffic of seed + i) and print "
                    "NMAC/episode, separation, completion, delay, cost and filter rates (mean +/- SE).")
    add_policy_arguments(ev)
    ev.add_argument("--checkpoint", type=Path, help="PPO checkpoint (same as --policy PATH.pt); with --policy "
                                                    "benchmarl, a BenchMARL export (uas_sep_env.adapters.benchmarl)")
    ev.add_argument("--episodes", type=positive, default=100)
    ev.add_argument("--seed", type=seed_arg, default=0)
    ev.add_argument("--num-envs", dest="num_envs", type=positive, default=50)
    ev.add_argument("--scenario", type=Path, help=".toml/.json scenario (default: the default one)")
    add_stack_arguments(ev, float_arg)
    ev.add_argument("--csv", type=Path, help="write per-episode records here")
    ev.add_argument("--json", type=Path, help="write the summary (mean, SE per metric) here")
    ev.add_argument("--threads", type=positive, default=1)
    add_overwrite_argument(ev)
    add_trust_pickle_argument(ev)


def _evaluation_policy(args: argparse.Namespace, layout: Any) -> tuple[Any, str]:
    """``(policy, its name)`` from ``--policy`` / ``--checkpoint``."""
    name = args.policy or "ppo"
    if args.checkpoint is not None and name == "benchmarl":  # a BenchMARL export
        from uas_sep_env.adapters.benchmarl import BenchMARLPolicy

        policy = BenchMARLPolicy.load(args.checkpoint, layout=layout)
        return policy, str(getattr(policy, "name", args.checkpoint))
    if args.checkpoint is not None:  # explicitly a PPO checkpoint, whatever its file name
        if args.policy is not None and args.policy != "ppo":
            raise ValueError(f"--checkpoint is a PPO checkpoint (or, with --policy benchmarl, a BenchMARL export); "
                             f"it has no effect with --policy {args.policy}: drop one of them")
        from uas_sep_env.baselines.ppo import PPOPolicy

        policy = PPOPolicy.load(args.checkpoint, layout=layout, deterministic=not args.sample, seed=args.seed)
        return policy, str(args.checkpoint)
    return make_policy(name, layout, seed=args.seed, sample=args.sample, trust_pickle=args.trust_pickle), name


def run_evaluate_command(args: argparse.Namespace) -> int:
    """Run ``uas-sep evaluate`` with parsed arguments; prints the summary to stdout.

    Raises:
        ValueError / TypeError / OSError: bad arguments or input files, or an output file that
            exists without ``--overwrite`` (the ``uas-sep`` entry point prints them as one line
            and exits with status 2); checked before any episode runs.
    """
    for flag in ("csv", "json"):
        if getattr(args, flag) is not None:
            check_output(getattr(args, flag), f"--{flag}", args.overwrite)
    if args.csv is not None and args.json is not None and Path(args.csv).resolve() == Path(args.json).resolve():
        raise ValueError(f"--csv and --json name the same file {args.csv}")
    torch.set_num_threads(args.threads)
    stack = stack_from_args(args)
    layout = make_airspace(args.scenario, 1, 750.0, 8, None, "cpu").layout
    policy, spec = _evaluation_policy(args, layout)
    result = evaluate(policy, episodes=args.episodes, seed=args.seed, transforms=stack.transforms(),
                      num_envs=args.num_envs, scenario=args.scenario, name=spec, progress=False)
    sys.stdout.write(f"{stack.label()}\n" + result.format_summary() + "\n")
    if args.csv is not None:
        result.to_csv(args.csv, overwrite=args.overwrite)
    if args.json is not None:
        summary = {k: {"mean": m, "se": se} for k, (m, se) in result.summary().items()}
        payload = {"policy": spec, "setting": stack.label(), "episodes": args.episodes, "seed": args.seed,
                   "summary": summary}
        write_text_atomic(args.json, json.dumps(json_safe(payload), indent=2, allow_nan=False) + "\n", "--json",
                          args.overwrite)
    return 0


def add_benchmark_parser(sub: argparse._SubParsersAction, int_arg, seed_arg) -> None:  # type: ignore[no-untyped-def]
    """Register ``benchmark`` on the ``uas-sep`` subcommand parser."""
    positive = int_arg(1)
    b = sub.add_parser(
        "benchmark", help="the leaderboard protocol: nominal and adversarial R in {0.25..1}, each with no "
                          "filter, the observation filter and the CBF filter (R_max 0.7); paired seeds",
        description="Fly POLICY under the fixed leaderboard protocol (uas_sep_env.apps.evaluation.benchmark), print "
                    "its leaderboard row and write every condition to JSON.")
    b.add_argument("policy", nargs="?", help=POLICY_HELP.format(names=", ".join(policy_names())))
    b.add_argument("--from-sweep", dest="from_sweep", type=Path,
                   help="read the conditions from this sweep's results (the paper sweep holds them all for the "
                        "shipped PPO) instead of flying POLICY")
    b.add_argument("--table", nargs="+", type=Path, metavar="JSON",
                   help="print the leaderboard table of these benchmark JSON files and exit")
    b.add_argument("--quick", action="store_true", help="10 episodes per condition instead of 100")
    b.add_argument("--episodes", type=positive, help="episodes per condition (instead of --quick)")
    b.add_argument("--seed", type=seed_arg, help="the first traffic seed (default 0); reaches module:attribute "
                                                 "policies as seed=")
    b.add_argument("--name", help="the name on the leaderboard (default: the policy argument)")
    b.add_argument("--json", type=Path, help="where to write the result (default outputs/benchmark/<name>.json)")
    b.add_argument("--num-envs", dest="num_envs", type=positive,
                   help="rows stepped together (default 400; conditions differing only in R share a batch)")
    b.add_argument("--scenario", type=Path, help=".toml/.json scenario (default: the default one, as on the "
                                                 "leaderboard)")
    b.add_argument("--threads", type=positive, default=1)
    b.add_argument("--sample", action="store_true", help="sample stochastic policies (default: argmax); reaches "
                                                         "module:attribute policies as sample=True")
    add_overwrite_argument(b)
    add_trust_pickle_argument(b)
    b.set_defaults(func=run_benchmark_command)


def _check_benchmark_flags(args: argparse.Namespace) -> None:
    """Refuse benchmark flags that the rest of the command line makes ineffective."""
    if args.table:
        extra = [flag for flag, value in (("POLICY", args.policy), ("--from-sweep", args.from_sweep),
                                          ("--json", args.json), ("--sample", args.sample)) if value]
        if extra:
            raise ValueError(f"--table only prints the table of its JSON files; {', '.join(extra)} would have no "
                             "effect")
        return
    if args.policy is None:
        raise ValueError("give POLICY (or --table JSON ...)")
    if args.quick and args.episodes is not None:
        raise ValueError("--quick sets 10 episodes per condition and --episodes sets them too; give one")
    if args.from_sweep is not None:
        given = [flag for flag, value in (("--seed", args.seed is not None), ("--scenario", args.scenario),
                                          ("--sample", args.sample), ("--num-envs", args.num_envs)) if value]
        if given:
            raise ValueError(f"--from-sweep reads the sweep's own seeds, scenario and policy; {', '.join(given)} "
                             "would have no effect: drop them")


def run_benchmark_command(args: argparse.Namespace) -> int:
    """Run ``uas-sep benchmark``: prints one line per condition and the leaderboard row."""
    import re

    from uas_sep_env.apps.evaluation.benchmark import Protocol, markdown_rows, run_benchmark

    _check_benchmark_flags(args)
    if args.table:
        from uas_sep_env.apps.evaluation.benchmark import rows_from_json

        sys.stdout.write(markdown_rows(rows_from_json(args.table)) + "\n")
        return 0
    episodes = args.episodes or (10 if args.quick else 100)
    seed = 0 if args.seed is None else args.seed
    if seed + episodes - 1 > 2**32 - 1:
        raise ValueError(f"seed + episodes - 1 = {seed + episodes - 1} exceeds 2**32 - 1")
    name = args.name or args.policy
    out = args.json or Path("outputs") / "benchmark" / (re.sub(r"[^A-Za-z0-9._-]+", "_", name) + ".json")
    check_output(out, "--json", args.overwrite)
    torch.set_num_threads(args.threads)
    protocol = Protocol(episodes=episodes, seed=seed)
    if args.from_sweep is not None:
        from uas_sep_env.apps.evaluation.benchmark import benchmark_from_sweep

        result = benchmark_from_sweep(args.from_sweep, name, protocol)
    else:
        layout = make_airspace(args.scenario, 1, 750.0, 8, None, "cpu").layout
        policy = make_policy(args.policy, layout, seed=seed, sample=args.sample, trust_pickle=args.trust_pickle)
        result = run_benchmark(policy, name, protocol, num_envs=args.num_envs or 400, scenario=args.scenario,
                               progress=lambda line: sys.stdout.write(line + "\n"))
    sys.stdout.write("\n" + markdown_rows([result.row()]) + "\n")
    path = result.write_json(out, overwrite=args.overwrite)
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
    add_policy_arguments(r)
    r.add_argument("--seed", type=seed_arg, default=0, help="the traffic seed (and seed= of module:attribute "
                                                            "policies that name it)")
    r.add_argument("--scenario", type=Path, help=".toml/.json scenario (default: the default one)")
    add_stack_arguments(r, float_arg)
    r.add_argument("--every", type=int_arg(1, 600), default=5, help="seconds between frames (default 5)")
    r.add_argument("--steps", type=int_arg(1), help="stop after this many seconds (default: the episode's end)")
    r.add_argument("--fps", type=int_arg(1, 60), default=8)
    r.add_argument("--window-m", dest="window_m", type=float_arg(100.0, 1e6),
                   help="zoom on a square this wide (m) around --center (default: the whole map)")
    r.add_argument("--center", type=_point, help="east,north of the zoom window (m; default 0,0); needs --window-m")
    r.add_argument("--out", type=Path, default=Path("outputs/episode.gif"),
                   help="NAME.gif (Pillow writes it; an MP4 is written beside it when the ffmpeg program is on "
                        "PATH), or NAME.mp4 (needs ffmpeg; the GIF is written beside it)")
    r.add_argument("--no-mp4", dest="mp4", action="store_false", help="GIF only")
    add_overwrite_argument(r)
    add_trust_pickle_argument(r)
    r.set_defaults(func=run_render_command)


def render_outputs(out: Path, mp4: bool, overwrite: bool) -> tuple[Path, bool]:
    """``(the GIF path, whether an MP4 is written beside it)`` for ``--out``, checked before the
    episode is flown.

    Raises:
        ValueError: a suffix other than ``.gif`` / ``.mp4``, an ``.mp4`` without ffmpeg on PATH
            or with ``--no-mp4``.
        FileExistsError: an output exists and ``overwrite`` is false.
    """
    import shutil

    suffix = out.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"--out {out}: render writes a .gif (Pillow) and, with the ffmpeg program, an .mp4; "
                         f"give --out {out.with_suffix('.gif')}")
    ffmpeg = shutil.which("ffmpeg") is not None
    if suffix == ".mp4" and not mp4:
        raise ValueError(f"--out {out} asks for an MP4 and --no-mp4 for none; give --out {out.with_suffix('.gif')}")
    if suffix == ".mp4" and not ffmpeg:
        raise ValueError(f"--out {out}: an MP4 needs the ffmpeg program on PATH (not found; matplotlib and Pillow "
                         f"encode MP4 only through it): install ffmpeg, or give --out {out.with_suffix('.gif')}")
    gif = out.with_suffix(".gif")
    check_output(gif, "--out", overwrite)
    if mp4 and ffmpeg:
        check_output(gif.with_suffix(".mp4"), "--out (its .mp4)", overwrite)
    return gif, mp4 and ffmpeg


def run_render_command(args: argparse.Namespace) -> int:
    """Run ``uas-sep render``: fly one episode, write the animation."""
    from uas_sep_env.adapters.envs._build import resolve_scenario
    from uas_sep_env.adapters.render import require_matplotlib
    from uas_sep_env.apps.animation import record_episode, write_animation

    require_matplotlib()
    if args.center is not None and args.window_m is None:
        raise ValueError("--center places the zoom window; it needs --window-m (the window's width in m)")
    gif, mp4 = render_outputs(Path(args.out), args.mp4, args.overwrite)
    torch.set_num_threads(1)
    stack = stack_from_args(args)
    scenario = resolve_scenario(args.scenario)
    layout = make_airspace(scenario, 1, 750.0, 8, None, "cpu").layout
    name = args.policy or "ppo"
    policy = make_policy(name, layout, seed=args.seed, sample=args.sample, trust_pickle=args.trust_pickle)
    frames, record = record_episode(policy, stack, seed=args.seed, scenario=scenario, every_s=args.every,
                                    max_steps=args.steps)
    box = stack.R_max * stack.bounds.kappa_pos_m if stack.filter != NO_FILTER else 0.0
    window = None if args.window_m is None else (*(args.center or (0.0, 0.0)), args.window_m)
    written = write_animation(frames, scenario, gif, box_m=box, title=f"{name}: {stack.label()}",
                              fps=args.fps, mp4=mp4, window=window, overwrite=args.overwrite)
    if record is not None:
        sys.stdout.write(f"episode (seed {args.seed}): NMAC {record.nmac_count}, mean min separation "
                         f"{record.mean_min_separation_m:.0f} m, delay {100 * record.mean_delay_fraction:+.1f} %\n")
    for path in written:
        sys.stdout.write(f"wrote {path} ({len(frames)} frames)\n")
    return 0
