"""What the predictive and the certified filters cost per step, and where their time goes.

Two parts, both on the batched TorchRL env flown ``--warmup`` steps into dense traffic with
hold codes, one torch thread:

* **whole steps**: the bare env, degradation (adversarial, R = 0.5), degradation +
  predictive filter (R_max = 0.5) and degradation + certified filter (R_max = 1) share one
  base env and are stepped in alternation, the order rotating every round
  (``stack_step_cost.measure``); printed: the minimum and median step and the median of the
  paired differences with the bare step of the same round;
* **parts of one assessment**, on the degraded rows of the last warm-up step (``Q`` pairs):
  each part timed ``--calls`` times per round, parts interleaved round by round, the median
  over rounds. Predictive: the worst-case state with the pairs gathered from the simulator's
  slot index (inside a chain the degradation's pass hands its gathered pairs over, so there
  the gather is cheaper), the kernel's float64 inputs, the plan kernel, the whole assessment
  and the whole decision (assessment + choice of codes). Certified: the pair list, the error
  radii, the kernel's inputs, the kernel, the whole decision.

Usage::

    python benchmarks/predictive_cost.py                      # B = 256
    python benchmarks/predictive_cost.py --batch 64 --rounds 20
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch
from stack_step_cost import measure, print_paired
from torchrl.envs import TransformedEnv

from uas_sep_env import UASSepTorchEnv
from uas_sep_env.bounds import PAPER_BOUNDS
from uas_sep_env.filters import GNSSDegradationTransform, plan_kernel
from uas_sep_env.filters.certified import plan_errors
from uas_sep_env.filters.fused import paper_worst_case_fused
from uas_sep_env.filters.pairs import read_pairs
from uas_sep_env.filters.predictive import plan_pairs, predictive_assessment, speed_law
from uas_sep_env.keys import ACTION_KEY
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.stages import CertifiedSafetyFilter, PredictiveSafetyFilter
from uas_sep_env.stages.context import StageContext

STACKS = ("degradation", "degradation + predictive", "degradation + certified",
          "degradation + certified (predictive fallback)")


def dense_rows(batch: int, warmup: int) -> tuple[StageContext, torch.Tensor]:
    """The degraded rows of step ``warmup`` of a hold rollout, as a filter's context, and
    the hold codes."""
    base = UASSepTorchEnv(num_envs=batch, seed=0, validate_actions=False)
    env = TransformedEnv(base, GNSSDegradationTransform(R=0.5))
    td = env.reset()
    hold = torch.ones(batch, base.n_flights, dtype=torch.long)
    with torch.inference_mode():
        for _ in range(warmup):
            td[ACTION_KEY] = hold
            td = env.step(td)["next"]
    observation = td["agents", "observation"].clone()
    active = td["agents", "active"].reshape(batch, base.n_flights).clone()
    ctx = StageContext(observation, active, ObservationLayout(), slot_index=base.airspace.slot_index())
    return ctx, hold


def parts(ctx: StageContext, hold: torch.Tensor) -> dict[str, Callable[[], object]]:
    """The timed parts (name -> zero-argument call), in print order."""
    layout, rows, index, law = ctx.layout, ctx.observation, ctx.slot_index, speed_law(30)
    num_rows = rows.numel() // rows.shape[-1]
    worst = paper_worst_case_fused(layout, rows, 0.5, PAPER_BOUNDS.kappa_pos_m, PAPER_BOUNDS.kappa_speed_mps, 5.0,
                                   None, index, write=False)
    out, own_row, _ = worst.state

    def inputs() -> plan_kernel.PlanPairs:
        return plan_pairs(worst.pairs.row, out[0], out[1], own_row, out[2], worst.pairs.directions)

    predictive_pairs = inputs()
    pairs = read_pairs(layout, rows, ctx.active, index)
    errors = plan_errors(pairs, 1.0, PAPER_BOUNDS)

    def certified_inputs() -> plan_kernel.PlanPairs:
        return plan_pairs(pairs.row, pairs.r_east, pairs.r_north, pairs.own_speed, pairs.speed,
                          (*pairs.own_direction, *pairs.direction))

    certified_pairs = certified_inputs()
    predictive, certified = PredictiveSafetyFilter(0.5), CertifiedSafetyFilter(1.0)

    def predictive_kernel() -> None:
        plan_kernel.predictive_rows(predictive_pairs, law, True, 200.0, np.full((num_rows, 3), np.inf))

    def certified_kernel() -> None:
        plan_kernel.certified_rows(certified_pairs, errors, law, 100.0, np.empty(plan_kernel.NUM_PLANS),
                                   np.full((num_rows, 3), np.inf), np.ones((num_rows, 3), dtype=np.int64))

    def fresh_context() -> StageContext:  # the pair list is cached per context
        return StageContext(rows, ctx.active, layout, slot_index=index)

    return {
        "predictive: worst case (pairs gathered)": lambda: paper_worst_case_fused(
            layout, rows, 0.5, PAPER_BOUNDS.kappa_pos_m, PAPER_BOUNDS.kappa_speed_mps, 5.0, None, index, write=False),
        "predictive: kernel inputs (float64)": inputs,
        "predictive: plan kernel": predictive_kernel,
        "predictive: whole assessment": lambda: predictive_assessment(
            layout, rows, 0.5, horizon_s=30, d_safe_m=200.0, bounds=PAPER_BOUNDS, index=index),
        "predictive: whole decision": lambda: predictive.decide(fresh_context(), hold),
        "certified: pair list": lambda: read_pairs(layout, rows, ctx.active, index),
        "certified: error radii": lambda: plan_errors(pairs, 1.0, PAPER_BOUNDS),
        "certified: kernel inputs (float64)": certified_inputs,
        "certified: plan kernel": certified_kernel,
        "certified: whole decision": lambda: certified.decide(fresh_context(), hold),
    }


def time_parts(calls: dict[str, Callable[[], object]], rounds: int, repeats: int) -> dict[str, list[float]]:
    """Per-round mean time (ms) of each part, parts interleaved within every round."""
    for call in calls.values():
        call()  # compile, fill caches
    samples: dict[str, list[float]] = {name: [] for name in calls}
    with torch.inference_mode():
        for _ in range(rounds):
            for name, call in calls.items():
                start = time.perf_counter()
                for _ in range(repeats):
                    call()
                samples[name].append(1e3 * (time.perf_counter() - start) / repeats)
    return samples


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--warmup", type=int, default=400, help="steps into dense traffic")
    parser.add_argument("--rounds", type=int, default=30)
    parser.add_argument("--steps", type=int, default=2, help="steps per stack per round")
    parser.add_argument("--calls", type=int, default=5, help="calls per part per round")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    samples, twin_of = measure(args.batch, args.warmup, args.rounds, args.steps, STACKS)
    print(f"torch {torch.__version__}, {args.threads} thread(s), B = {args.batch}, {args.rounds} rounds x "
          f"{args.steps} steps after {args.warmup} warm-up steps (hold codes)")
    print_paired(samples, width=56, title="whole step", twin_of=twin_of)
    ctx, hold = dense_rows(args.batch, args.warmup)
    pairs = int(ctx.slot_index.row.shape[0])
    print(f"\nparts of one assessment, Q = {pairs} pairs ({args.rounds} rounds x {args.calls} calls, median)")
    print(f"{'part':40s} {'median ms':>10s} {'min ms':>8s} {'% of bare step':>15s}")
    bare_step = statistics.median(samples["bare env"])
    for name, times in time_parts(parts(ctx, hold), args.rounds, args.calls).items():
        median = statistics.median(times)
        print(f"{name:40s} {median:10.3f} {min(times):8.3f} {100.0 * median / bare_step:14.1f}%")


if __name__ == "__main__":
    main()
