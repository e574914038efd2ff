"""Evaluate the shipped PPO checkpoint and the non-learned baselines on 100 seeded episodes.

Not a timed test: this produces the figures of ``docs/baselines.md``. Episode ``i`` flies
the traffic of seed ``i`` for every policy and every transform stack.

Usage::

    python benchmarks/evaluate_policies.py                 # PPO + HoldSpeed + Random + rule
    python benchmarks/evaluate_policies.py --degradation   # + PPO under GNSS degradation
    python benchmarks/evaluate_policies.py --checkpoint outputs/train/best.pt --episodes 20
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

import torch
from uas_sep_env.baselines import HoldSpeed, RandomPolicy, RuleBasedPolicy
from uas_sep_env.baselines.ppo import PPOPolicy, shipped_checkpoint_path

from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv
from uas_sep_env.apps.evaluation import EvaluationResult, evaluate
from uas_sep_env.apps.evaluation.cli import degradation_transform

TARGET_NMAC = 0.05
TARGET_COMPLETED = 0.99
TARGET_DELAY = 0.10


def _row(label: str, result: EvaluationResult) -> str:
    s = result.summary()
    nmac, nmac_se = s["nmac_count"]
    sep, sep_se = s["mean_min_separation_m"]
    done, _ = s["completed_fraction"]
    delay, delay_se = s["mean_delay_fraction"]
    changes, _ = s["speed_changes"]
    return (
        f"| {label} | {nmac:.2f} ± {nmac_se:.2f} | {sep:.0f} ± {sep_se:.0f} | {100 * done:.2f} | "
        f"{100 * delay:+.1f} ± {100 * delay_se:.1f} | {changes:.0f} |"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--num-envs", type=int, default=50)
    parser.add_argument("--checkpoint", type=Path, default=None)
    parser.add_argument(
        "--degradation",
        action="store_true",
        help="also evaluate PPO under GNSSDegradation (deterministic) at R in 0..1",
    )
    parser.add_argument("--only-ppo", action="store_true")
    parser.add_argument("--json", type=Path, default=None, help="write all summaries here")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO)
    torch.set_num_threads(args.threads)
    layout = UASSepTorchEnv(num_envs=1).layout
    path = args.checkpoint if args.checkpoint is not None else shipped_checkpoint_path()
    ppo = PPOPolicy.load(path, layout=layout, deterministic=True)
    policies = [("PPO (nominal)", ppo)]
    if not args.only_ppo:
        policies += [
            ("HoldSpeed", HoldSpeed()),
            ("RandomPolicy", RandomPolicy(seed=0)),
            ("RuleBased (CPA + right of way)", RuleBasedPolicy(layout)),
        ]
    kw = {"episodes": args.episodes, "seed": args.seed, "num_envs": args.num_envs}
    out = sys.stdout
    header = (
        "| policy | NMAC / episode | mean min separation (m) | flights completed (%) | "
        "mean delay (% of nominal) | speed changes / episode |\n|---|---|---|---|---|---|"
    )
    out.write(
        f"{args.episodes} seeded episodes (seeds {args.seed}..{args.seed + args.episodes - 1}) "
        "of the default scenario, nominal observations, mean ± standard error\n\n"
    )
    out.write(header + "\n")
    summaries = {}
    for label, policy in policies:
        result = evaluate(policy, progress=sys.stderr.isatty(), **kw)
        summaries[label] = result.summary()
        out.write(_row(label, result) + "\n")
        out.flush()
    s = summaries["PPO (nominal)"]
    met = (
        s["nmac_count"][0] <= TARGET_NMAC
        and s["completed_fraction"][0] >= TARGET_COMPLETED
        and s["mean_delay_fraction"][0] <= TARGET_DELAY
    )
    out.write(
        f"\nPPO targets (NMAC <= {TARGET_NMAC}, completed >= {100 * TARGET_COMPLETED:.0f}%, "
        f"delay <= {100 * TARGET_DELAY:.0f}%): {'met' if met else 'NOT met'}\n"
    )
    if args.degradation:
        out.write("\nPPO without any filter under GNSSDegradation (adversarial, deterministic)\n\n")
        out.write("| R | NMAC / episode | mean min separation (m) |\n|---|---|---|\n")
        for r in (0.0, 0.25, 0.5, 0.75, 1.0):
            result = evaluate(
                ppo, transforms=[degradation_transform(r, "deterministic")], progress=sys.stderr.isatty(), **kw
            )
            summaries[f"PPO degraded R={r}"] = result.summary()
            sm = result.summary()
            out.write(
                f"| {r:.2f} | {sm['nmac_count'][0]:.2f} ± {sm['nmac_count'][1]:.2f} | "
                f"{sm['mean_min_separation_m'][0]:.0f} ± {sm['mean_min_separation_m'][1]:.0f} |\n"
            )
            out.flush()
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(
            json.dumps({k: {m: list(v) for m, v in sm.items()} for k, sm in summaries.items()}, indent=2)
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
