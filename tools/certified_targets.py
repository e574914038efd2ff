"""Check issue 28's "done when" targets for an action filter: paired episodes of the shipped PPO.

Flies ``--episodes`` seeded episodes (seeds ``--seed`` ...) at R = 0 (nominal: the adversary at R = 0
is the identity) and at R = 1
under the paper's adversary (``adversarial``, ``hide_danger``), each with no filter and with
the filter, in one batch per filter (row ``k`` of every setting flies seed ``seed + k``, so
the settings are paired by episode), and prints NMAC/episode with 95 % Student-t intervals,
the paired difference filter - no filter at R = 0 and the filtered share of unfiltered at
R = 1, with the filter's override and infeasibility rates.

Usage::

    OMP_NUM_THREADS=1 python tools/certified_targets.py --filter certified --r-max 1.0 --episodes 100
    python tools/certified_targets.py --filter certified --param horizon_s=15 --episodes 10
"""

from __future__ import annotations

import argparse
import ast
import math
import time

import torch
from uas_sep_env.baselines.registry import make_policy

from uas_sep_env.apps.evaluation.batched import fly_stacks
from uas_sep_env.apps.experiments.stats import mean_ci, paired_difference, paired_ratio
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.stages.stack import NO_FILTER, StageStack


def _param(text: str) -> tuple[str, object]:
    key, _, value = text.partition("=")
    try:
        return key, ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return key, value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--filter", default="certified")
    parser.add_argument("--r-max", dest="r_max", type=float, default=1.0)
    parser.add_argument("--param", action="append", type=_param, default=[], help="filter keyword, key=value")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--policy", default="ppo")
    args = parser.parse_args()
    torch.set_num_threads(1)
    policy = make_policy(args.policy, ObservationLayout(), seed=args.seed)
    records = {}
    for name in (NO_FILTER, args.filter):
        params = dict(args.param) if name != NO_FILTER else {}
        stacks = [StageStack(threat="adversarial", R=0.0, filter=name, R_max=args.r_max, filter_params=params),
                  StageStack(threat="adversarial", R=1.0, filter=name, R_max=args.r_max, filter_params=params)]
        start = time.perf_counter()
        nominal, attacked = fly_stacks(policy, stacks, args.episodes, args.seed)
        print(f"{name}: {2 * args.episodes} episodes in {time.perf_counter() - start:.0f} s", flush=True)
        records[name] = {0.0: nominal, 1.0: attacked}
    for R in (0.0, 1.0):
        by = {name: {r.seed: float(r.nmac_count) for r in records[name][R]} for name in records}
        for name in records:
            mean, half = mean_ci(list(by[name].values()))
            extra = ""
            if name != NO_FILTER:
                rec = records[name][R]
                decisions = sum(r.decisions for r in rec)
                overrides = sum(r.override_rate * r.decisions for r in rec if r.decisions)
                infeasible = sum(r.infeasible_rate * r.decisions for r in rec if r.decisions)
                extra = (f"  overrides {overrides / max(decisions, 1):.2%}, infeasible (uncertified) "
                         f"{infeasible / max(decisions, 1):.2%}")
            print(f"R={R:g} {name:12s} NMAC/episode {mean:.3f} ± {half:.3f}{extra}")
        d = paired_difference(by[args.filter], by[NO_FILTER])
        print(f"R={R:g} paired difference {args.filter} - none: {d.mean:+.3f} [{d.low:+.3f}, {d.high:+.3f}]")
        if R == 1.0 and d.mean_b > 0:
            share = paired_ratio(by[args.filter], by[NO_FILTER])
            low, high = (d.mean_b + d.low) / d.mean_b, (d.mean_b + d.high) / d.mean_b
            interval = f" (the paired difference over the unfiltered mean: [{low:.1%}, {high:.1%}])" \
                if math.isfinite(d.low) else ""
            print(f"R=1 filtered / unfiltered: {share.ratio:.1%} [{share.low:.1%}, {share.high:.1%}] "
                  f"(paired ratio, delta method){interval}")


if __name__ == "__main__":
    main()
