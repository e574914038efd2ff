"""Sweep throughput on a fixed slice of the paper grid: agent-steps per second, policy
inference and filters included.

The slice is the paper sweep (``paper.toml``, all 357 configurations) with ``--episodes``
episodes each (default 2: 714 episodes, about 26 M agent-steps), run exactly as
``uas-sep sweep`` runs it (chunks of ``--rows`` rows, ``--workers`` processes with one torch
thread each) into a temporary results file. Prints the wall time, the overall agent-steps/s,
the per-filter rate of the chunks' episode loops, and the projected wall time of the full
grid (35,700 episodes) three ways: from the slice's wall time, from its chunks' worker time
per episode, and from the worker processes' CPU time (on a busy machine the CPU figure moves
least with the other jobs). Nothing is asserted.

    python benchmarks/sweep_throughput.py                       # shipped PPO checkpoint
    python benchmarks/sweep_throughput.py --policy ppo_untrained --episodes 1 --workers 2
    python benchmarks/sweep_throughput.py --tanh exact     # the network's exact activations
"""

from __future__ import annotations

import argparse
import logging
import resource
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path

from uas_sep_env.apps.experiments import ChunkResult, load_sweep, plan_chunks, run_sweep


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=2, help="episodes per configuration in the slice")
    parser.add_argument("--rows", type=int, default=512, help="batch rows per chunk")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--policy", default=None, help="policy kind override (default: the sweep's, ppo)")
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--tanh", choices=("exact", "fast"), default=None,
                        help="the PPO network's activations (policy.tanh; default: the sweep's, fast)")
    parser.add_argument("--no-compile", dest="compile", action="store_false")
    parser.add_argument("--backend", default="local", choices=("local", "ray"))
    parser.add_argument("--keep", type=Path, default=None,
                        help="write the slice's results here (kept; compare with `uas-sep compare`) instead of a "
                             "temporary file")
    parser.add_argument("--max-chunks", dest="max_chunks", type=int, default=None,
                        help="run only the first chunks of the slice (a smoke test; no projection)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)

    full = load_sweep("paper")
    changes: dict[str, object] = {"episodes": args.episodes}
    if args.policy or args.checkpoint or args.tanh:
        policy = full.to_dict()["policy"]
        policy["kind"] = args.policy or policy["kind"]
        policy["checkpoint"] = args.checkpoint
        if args.tanh or policy["kind"] not in ("ppo", "ppo_untrained"):
            policy["tanh"] = args.tanh or "exact"
        changes["policy"] = policy
    sweep = full.with_overrides(**changes)
    chunks = plan_chunks(sweep, set(), args.rows, args.workers)
    filters = {c.index: c.filter for c in chunks}
    per_filter: dict[str, list[ChunkResult]] = defaultdict(list)
    print(f"slice: {len(sweep.configurations())} configurations x {sweep.episodes} episodes = "
          f"{sweep.total_episodes} episodes in {len(chunks)} chunks of <= {args.rows} rows; "
          f"policy {sweep.policy.kind} (tanh {sweep.policy.tanh}); {args.workers} workers x 1 thread; "
          f"compile={args.compile}")
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        summary = run_sweep(sweep, args.keep or Path(tmp) / "slice.jsonl", backend=args.backend, workers=args.workers,
                            rows_per_chunk=args.rows, compile_policy=args.compile, progress=True,
                            max_chunks=args.max_chunks,
                            on_chunk=lambda r: per_filter[filters[r.index]].append(r))
        wall = time.perf_counter() - start
    children, own = resource.getrusage(resource.RUSAGE_CHILDREN), resource.getrusage(resource.RUSAGE_SELF)
    workers_cpu = children.ru_utime + children.ru_stime   # the worker processes, reaped by now
    parent_cpu = own.ru_utime + own.ru_stime
    print(f"wall {wall:.1f} s, {summary.agent_steps / 1e6:.2f} M agent-steps, "
          f"{summary.agent_steps / wall / 1e3:.0f} k agent-steps/s overall "
          f"(setup, worker start-up and policy compilation included)")
    print(f"CPU: workers {workers_cpu:.1f} s, this (parent) process {parent_cpu:.1f} s "
          f"(less sensitive than wall time to other jobs on the machine)")
    full_episodes = Counter(c.filter for c in full.configurations())
    worker_s = 0.0
    for f, results in per_filter.items():
        steps = sum(r.agent_steps for r in results)
        loop = sum(r.wall_s for r in results)
        busy = loop + sum(r.setup_s for r in results)
        eps = sum(r.episodes for r in results)
        worker_s += full_episodes[f] * full.episodes * busy / eps
        print(f"  {f:12s} {eps:5d} episodes, {steps / eps:8.0f} agent-steps/episode, "
              f"{steps / loop / 1e3:6.0f} k agent-steps/s per worker (episode loop), "
              f"{1e3 * busy / eps:6.1f} worker-ms/episode (chunk set-up included)")
    if args.max_chunks is not None:
        return 0
    scale = full.total_episodes / sweep.total_episodes
    print(f"projected full paper grid ({full.total_episodes} episodes): "
          f"{summary.agent_steps * scale / 1e9:.2f} G agent-steps, ~{wall * scale / 60:.0f} min at this rate; "
          f"~{worker_s / args.workers / 60:.1f} min from the chunks' worker time per episode "
          f"(split evenly over {args.workers} workers; start-up and the last chunk's tail not included, "
          f"each worker's policy compilation in its first chunk is); "
          f"~{workers_cpu * scale / args.workers / 60:.1f} min from the workers' CPU time")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
