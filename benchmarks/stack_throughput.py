"""Env-steps per second of a Gymnasium stage stack: one ``UASSep-v0`` vs the vector env.

The stack is the paper's setting -- adversarial degradation, then the CBF action filter and
the observation filter (``--stack``) -- applied with the wrappers of
:mod:`uas_sep_env.wrappers` to a single env and with those of
:mod:`uas_sep_env.wrappers.vector` to ``gym.make_vec("UASSep-v0", num_envs,
vectorization_mode="vector_entry_point")``. Both fly hold actions through a warm-up into
dense traffic, then are timed on the same number of steps; an env-step is one sub-env
advancing one second (a vector step of ``num_envs`` sub-envs counts ``num_envs``).

Usage::

    python benchmarks/stack_throughput.py                    # 64 sub-envs, full stack
    python benchmarks/stack_throughput.py --num-envs 256 --stack degradation
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch
from uas_sep_env.wrappers import vector

import uas_sep_env  # noqa: F401  (registers UASSep-v0)
from uas_sep_env import wrappers

STACKS: dict[str, Callable[[object], list]] = {
    "none": lambda m: [],
    "degradation": lambda m: [lambda e: m.GNSSDegradation(e, R=0.5)],
    "paper": lambda m: [lambda e: m.GNSSDegradation(e, R=0.5),
                        lambda e: m.CBFActionFilter(e, R_max=0.7),
                        lambda e: m.ObservationFilter(e, R_max=0.7)],
}


def timed(step: Callable[[], None], steps: int) -> float:
    """Seconds of wall time for ``steps`` calls."""
    start = time.perf_counter()
    for _ in range(steps):
        step()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, default=64)
    parser.add_argument("--stack", choices=sorted(STACKS), default="paper")
    parser.add_argument("--warmup", type=int, default=300, help="steps into dense traffic")
    parser.add_argument("--steps", type=int, default=200, help="timed steps")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    single = gym.make("UASSep-v0")
    for build in STACKS[args.stack](wrappers):
        single = build(single)
    envs = gym.make_vec("UASSep-v0", num_envs=args.num_envs, vectorization_mode="vector_entry_point")
    for build in STACKS[args.stack](vector):
        envs = build(envs)
    n = single.unwrapped.n_flights
    hold, holds = np.ones(n, dtype=np.int64), np.ones((args.num_envs, n), dtype=np.int64)
    single.reset(seed=0)
    envs.reset(seed=0)
    for _ in range(args.warmup):
        single.step(hold)
        envs.step(holds)
    t_single = timed(lambda: single.step(hold), args.steps)
    t_vector = timed(lambda: envs.step(holds), args.steps)
    single_rate = args.steps / t_single
    vector_rate = args.steps * args.num_envs / t_vector
    print(f"torch {torch.__version__}, {args.threads} thread(s), stack {args.stack!r}, "
          f"warm-up {args.warmup} steps, {args.steps} timed steps")
    print(f"single UASSep-v0 + stack          {single_rate:10.0f} env-steps/s")
    print(f"vector env ({args.num_envs:3d} sub-envs) + stack {vector_rate:10.0f} env-steps/s  "
          f"({vector_rate / single_rate:.1f}x)")


if __name__ == "__main__":
    main()
