"""Whole-step cost of stage stacks on the batched TorchRL env, paired with the bare step.

What a user pays per ``env.step`` for each stage stack: the bare env and each stack
(degradation; + observation filter; + CBF filter; + CBF filter + observation filter;
+ predictive filter; + certified filter; each per-aircraft threat model), each on a base env
of its own, seeded alike and flown ``--warmup`` steps into dense traffic (the transforms hand
their stages to that env's simulator at the first reset), are stepped in alternation (the
order rotates every round), so each stack's sustained step time can be paired with the bare
step time of the same round. It prints the minimum and median step time and the median of
the paired differences, the figure least moved by a machine whose load drifts during the run.

Usage::

    python benchmarks/stack_step_cost.py                    # B = 256, one thread
    python benchmarks/stack_step_cost.py --batch 64 --rounds 80
    python benchmarks/stack_step_cost.py --stacks "degradation,degradation + predictive"
    python benchmarks/stack_step_cost.py --given      # and each stack given to the simulator
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from typing import Any

import torch
from torchrl.envs import Compose, Transform, TransformedEnv

from uas_sep_env import UASSepTorchEnv
from uas_sep_env.filters import (
    CBFActionFilterTransform,
    GNSSDegradationTransform,
    ObservationFilterTransform,
    PredictiveFilterTransform,
)
from uas_sep_env.keys import ACTION_KEY
from uas_sep_env.stages import make_filter, make_threat
from uas_sep_env.stages.torchrl import StageTransform

STACKS: dict[str, Callable[[], Transform]] = {
    "degradation": lambda: GNSSDegradationTransform(R=0.5),
    "degradation + observation filter": lambda: Compose(
        GNSSDegradationTransform(R=0.5), ObservationFilterTransform(R_max=0.5)),
    "degradation + CBF": lambda: Compose(GNSSDegradationTransform(R=0.5), CBFActionFilterTransform(R_max=0.5)),
    "degradation + CBF + observation filter": lambda: Compose(
        GNSSDegradationTransform(R=0.5), CBFActionFilterTransform(R_max=0.5), ObservationFilterTransform(R_max=0.5)),
    "degradation + predictive": lambda: Compose(GNSSDegradationTransform(R=0.5), PredictiveFilterTransform(R_max=0.5)),
    "degradation + certified": lambda: Compose(GNSSDegradationTransform(R=0.5),
                                               StageTransform(make_filter("certified", 1.0))),
    "gauss_markov": lambda: StageTransform(make_threat("gauss_markov", R=0.5)),
    "dropout": lambda: StageTransform(make_threat("dropout", R=0.5)),
    "heading": lambda: StageTransform(make_threat("heading", R=0.5)),
    "spoofing": lambda: StageTransform(make_threat("spoofing", R=0.5)),
}



def _stages_of(transform: Transform) -> list:
    """The stages of a stack's transforms, innermost first."""
    return [t.stage for t in (transform.transforms if isinstance(transform, Compose) else [transform])]


def measure(batch: int, warmup: int, rounds: int, steps: int,
            stacks: tuple[str, ...] = tuple(STACKS), given: bool = False) -> dict[str, list[float]]:
    """Per-round mean step times (ms) of the bare env and each stack named in ``stacks``
    (with ``given``, also each stack given to the simulator, ``UASSepTorchEnv(stages=...)``,
    flown into the same traffic by the same seed and actions)."""
    def base() -> UASSepTorchEnv:
        return UASSepTorchEnv(num_envs=batch, seed=0, validate_actions=False)

    envs = {"bare env": base(), **{name: TransformedEnv(base(), STACKS[name]()) for name in stacks}}
    own = {f"{name} [stages=]": UASSepTorchEnv(num_envs=batch, seed=0, validate_actions=False,
                                               stages=_stages_of(STACKS[name]()))
           for name in (stacks if given else ())}
    envs.update(own)
    return paired_rounds(envs, batch, warmup, rounds, steps)


def paired_rounds(envs: dict[str, Any], batch: int, warmup: int, rounds: int, steps: int) -> dict[str, list[float]]:
    """Fly every env (the first the bare one) ``warmup`` hold steps into dense traffic, then
    step them in alternation, ``steps`` sustained steps each per round, the order rotating
    every round; per-round mean step times (ms) by name."""
    tds = {name: env.reset() for name, env in envs.items()}
    hold = torch.ones(batch, next(iter(envs.values())).n_flights, dtype=torch.long)
    names = list(envs)
    samples: dict[str, list[float]] = {name: [] for name in names}
    with torch.inference_mode():
        for name in names:
            td = tds[name]
            for _ in range(warmup):
                td[ACTION_KEY] = hold
                td = envs[name].step(td)["next"]
            tds[name] = td
        for r in range(rounds):
            for name in names[r % len(names):] + names[:r % len(names)]:
                start = time.perf_counter()
                for _ in range(steps):
                    current = tds[name]
                    current[ACTION_KEY] = hold
                    tds[name] = envs[name].step(current)["next"]
                samples[name].append(1e3 * (time.perf_counter() - start) / steps)
    return samples


def print_paired(samples: dict[str, list[float]], width: int = 52, title: str = "configuration") -> None:
    """Each configuration's minimum and median step time and the median over rounds of its
    difference with the bare env's (the first) round, in ms and as a share of the bare step."""
    bare = next(iter(samples.values()))
    print(f"{title:{width}s} {'min ms':>8s} {'median':>8s} {'paired +ms':>11s} {'paired %':>9s}")
    for name, times in samples.items():
        paired = statistics.median(t - b for t, b in zip(times, bare, strict=True))
        share = 100.0 * paired / statistics.median(bare)
        print(f"{name:{width}s} {min(times):8.3f} {statistics.median(times):8.3f} {paired:+11.3f} {share:+8.1f}%")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--warmup", type=int, default=400, help="steps into dense traffic")
    parser.add_argument("--rounds", type=int, default=30)
    parser.add_argument("--steps", type=int, default=10, help="sustained steps per stack per round")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--given", action="store_true",
                        help="also time each stack given to the simulator (UASSepTorchEnv(stages=...))")
    parser.add_argument("--stacks", default=",".join(STACKS),
                        help=f"comma-separated stacks to pair with the bare step, of: {', '.join(STACKS)}")
    args = parser.parse_args()
    stacks = tuple(name.strip() for name in args.stacks.split(",") if name.strip())
    unknown = [name for name in stacks if name not in STACKS]
    if unknown:
        parser.error(f"unknown --stacks {unknown}; choose from {list(STACKS)}")
    torch.set_num_threads(args.threads)
    samples = measure(args.batch, args.warmup, args.rounds, args.steps, stacks, args.given)
    print(f"torch {torch.__version__}, {args.threads} thread(s), B = {args.batch}, {args.rounds} rounds x "
          f"{args.steps} steps after {args.warmup} warm-up steps")
    print_paired(samples)


if __name__ == "__main__":
    main()
