"""Where a sweep step's time goes: policy, simulator, stages, and the TorchRL / runner rest.

Runs one chunk of each filter of the paper sweep (the first ``--rows`` units of the chunk
``plan_chunks`` makes for ``--episodes`` episodes per configuration), exactly as
:func:`uas_sep_env.apps.experiments.runner.run_chunk` does (same env, transforms, policy and
episode loop, :func:`uas_sep_env.apps.evaluation.runner.run_episodes`), with timers around

* the policy call (the shipped PPO network, one forward per step over every flying
  aircraft of every row, called as ``run_chunk`` calls it),
* the simulator step (:meth:`BatchedAirspace.step`: motion, sensing, safety bookkeeping;
  a stage fused into the sensing pass, as the observation filter is on the CPU kernel, is
  counted here),
* the simulator's TorchRL adapter (``UASSepTorchEnv._step`` minus the simulator step:
  building the output TensorDict),
* the stage transforms (their ``_inv_call`` for actions and ``_step`` for observations,
  outside the simulator),

and prints each as a share of the episode loop's wall time; the rest is TorchRL's
``step`` / ``step_mdp`` plumbing and the runner's own bookkeeping. Timers add ~2 us per
call. Nothing is asserted.

    python benchmarks/sweep_profile.py                    # 64 rows per filter, eager policy
    python benchmarks/sweep_profile.py --rows 16 --compile
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import torch

from uas_sep_env.apps.evaluation.runner import run_episodes
from uas_sep_env.apps.experiments import load_sweep, plan_chunks
from uas_sep_env.apps.experiments.allocator import keep_freed_memory
from uas_sep_env.apps.experiments.runner import _layout, build_policy, chunk_env, scenario_of

PARTS = ("policy", "simulator step", "env adapter", "stage transforms", "TorchRL + runner (rest)")


class Timers:
    """Accumulated seconds per part; :meth:`wrap` times a callable into a part."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)

    def wrap(self, part: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            start = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.seconds[part] += time.perf_counter() - start
        return timed


def profile_chunk(definition: Any, chunk: Any, policy: Any, scenario: Any,
                  device: str = "cpu") -> tuple[dict[str, float], float, int]:
    """``(seconds per part, loop wall s, agent-steps)`` of one chunk's episode loop."""
    env, base, _ = chunk_env(chunk, definition, scenario, device)
    timers = Timers()
    airspace = base.airspace
    airspace.step = timers.wrap("simulator step", airspace.step)
    base._step = timers.wrap("env adapter", base._step)
    for t in env.transform:
        t._inv_call = timers.wrap("stage transforms", t._inv_call)
        t._step = timers.wrap("stage transforms", t._step)
    act = timers.wrap("policy", policy)  # as run_chunk calls it
    seeds = [definition.seed + u.episode for u in chunk.units]
    if hasattr(policy, "reset"):
        policy.reset(seeds[0])
    start = time.perf_counter()
    with torch.inference_mode():
        _, stats = run_episodes(env, base, act, seeds)
    wall = time.perf_counter() - start
    parts = dict(timers.seconds)
    parts["env adapter"] = parts.get("env adapter", 0.0) - parts.get("simulator step", 0.0)
    parts["TorchRL + runner (rest)"] = wall - sum(parts.values())
    return parts, wall, stats.agent_steps


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rows", type=int, default=64, help="batch rows per filter's chunk")
    parser.add_argument("--episodes", type=int, default=2, help="episodes per configuration in the plan")
    parser.add_argument("--filters", nargs="+", default=["none", "observation", "action"])
    parser.add_argument("--compile", action="store_true", help="torch.compile the policy, as sweeps do")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    keep_freed_memory()  # as the sweep's workers do
    definition = load_sweep("paper").with_overrides(episodes=args.episodes)
    scenario = scenario_of(definition)
    policy = build_policy(definition, _layout(definition, scenario), args.compile)
    first = {}
    for chunk in plan_chunks(definition, set(), 512):
        first.setdefault(chunk.filter, chunk)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), policy "
          f"{definition.policy.kind} (compile={args.compile}), {args.rows} rows per filter")
    print(f"{'filter':<13}{'loop s':>8}{'k agent-steps/s':>17}" + "".join(f"{p:>26}" for p in PARTS))
    for name in args.filters:
        chunk = replace(first[name], units=first[name].units[:args.rows])
        parts, wall, steps = profile_chunk(definition, chunk, policy, scenario)
        cells = "".join(f"{parts.get(p, 0.0):>17.2f} s {100 * parts.get(p, 0.0) / wall:>4.0f} %" for p in PARTS)
        print(f"{name:<13}{wall:>8.1f}{steps / wall / 1e3:>17.0f}{cells}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
