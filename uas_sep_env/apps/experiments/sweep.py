"""Run a sweep: plan the chunks not yet recorded, execute them on a backend, append records.

Backends (all give the same records for the same sweep and ``rows_per_chunk``, because a
record depends only on its row's configuration and seed and on the chunk it ran in):

* ``"local"`` -- ``workers`` processes (``spawn``), one torch thread each; records stream
  back through a queue as rows finish. ``workers=1`` runs in this process.
* ``"ray"`` -- one Ray task per chunk (``num_cpus=1``) on ``ray.init(address=...)`` or a
  local instance; a chunk's records come back when the chunk ends.

Only this (parent) process writes the results file, so a run killed at any moment loses at
most the episodes in flight; restarting with the same command skips what is recorded.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm

from .allocator import keep_freed_memory
from .runner import (
    Chunk,
    ChunkResult,
    _layout,
    build_policy,
    plan_chunks,
    policy_digest,
    run_chunk,
    scenario_digest,
    scenario_of,
)
from .spec import SweepDefinition
from .store import RecordPlan, ResultsStore

__all__ = ["SweepSummary", "run_sweep", "sweep_fingerprint", "BACKENDS"]

logger = logging.getLogger(__name__)

BACKENDS: tuple[str, ...] = ("local", "ray")


@dataclass(frozen=True)
class SweepSummary:
    """What a :func:`run_sweep` call did.

    Attributes:
        results: The results file.
        total_episodes: Episodes in the sweep (configurations x episodes).
        skipped: Episodes already recorded when the run started.
        run: Episodes recorded by this run.
        chunks: Chunks run.
        wall_s: Wall time of the run (s), setup and compilation included.
        agent_steps: Flying-aircraft decisions of the episodes recorded by this run.
        worker_s: Sum over chunks of their episode-loop time (s).
    """

    results: Path
    total_episodes: int
    skipped: int
    run: int
    chunks: int
    wall_s: float
    agent_steps: int
    worker_s: float

    @property
    def agent_steps_per_s(self) -> float:
        """Agent-steps per wall second of the whole run (policy inference and filters included)."""
        return self.agent_steps / self.wall_s if self.wall_s > 0 else float("nan")

    def describe(self) -> str:
        """One line for humans."""
        return (f"{self.run} episodes run ({self.skipped} already recorded, "
                f"{self.skipped + self.run}/{self.total_episodes} done) in {self.chunks} chunks, "
                f"{self.wall_s:.0f} s wall, {self.agent_steps / 1e6:.1f} M agent-steps, "
                f"{self.agent_steps_per_s / 1e3:.0f} k agent-steps/s -> {self.results}")


def sweep_fingerprint(definition: SweepDefinition) -> tuple[str, dict[str, Any]]:
    """``(fingerprint, header info)`` of a sweep: the definition plus digests of the
    policy (checkpoint contents) and the scenario."""
    scenario = scenario_of(definition)
    extra = {"policy_digest": policy_digest(definition, _layout(definition, scenario)),
             "scenario_digest": scenario_digest(scenario)}
    info = {"sweep": definition.to_dict(), "extra": extra,
            "configurations": len(definition.configurations())}
    return definition.fingerprint(extra), info


# ---------------------------------------------------------------------- worker side
_WORKER: dict[str, Any] = {}


def _exit_when_orphaned(parent: int) -> None:
    """A killed parent must not leave workers behind (idle or mid-chunk) on a shared machine."""
    while True:
        time.sleep(1.0)
        if os.getppid() != parent:
            os._exit(1)


def _worker_init(definition: SweepDefinition, compile_policy: bool, threads: int,
                 channel: Any, stop: Any, parent: int) -> None:
    threading.Thread(target=_exit_when_orphaned, args=(parent,), daemon=True).start()
    keep_freed_memory()  # this worker's heap keeps the policy's activations (no page faults per step)
    torch.set_num_threads(threads)
    scenario = scenario_of(definition)
    _WORKER.update(definition=definition, scenario=scenario, channel=channel, stop=stop, parent=parent,
                   policy=build_policy(definition, _layout(definition, scenario), compile_policy))


def _worker_chunk(chunk: Chunk) -> ChunkResult:
    w = _WORKER
    channel = w["channel"]

    def emit(records: list[dict[str, Any]]) -> None:
        channel.put(("records", chunk.index, records))

    def progress(fraction: float) -> None:
        channel.put(("progress", chunk.index, fraction))

    def should_stop() -> bool:  # the parent asked (Ctrl-C, an error elsewhere) or was killed
        return bool(w["stop"].is_set()) or os.getppid() != w["parent"]

    return run_chunk(chunk, w["definition"], w["policy"], emit, progress, should_stop, w["scenario"])


def _ray_chunk(chunk: Chunk, definition: SweepDefinition, compile_policy: bool,
               threads: int) -> tuple[ChunkResult, list[dict[str, Any]]]:
    key = (definition.fingerprint(), compile_policy)
    if _WORKER.get("key") != key:
        torch.set_num_threads(threads)
        scenario = scenario_of(definition)
        _WORKER.update(key=key, definition=definition, scenario=scenario,
                       policy=build_policy(definition, _layout(definition, scenario), compile_policy))
    records: list[dict[str, Any]] = []
    result = run_chunk(chunk, definition, _WORKER["policy"], records.extend, scenario=_WORKER["scenario"])
    return result, records


# ---------------------------------------------------------------------- parent side
class _Progress:
    """tqdm over the whole sweep in episodes, advanced by finished records and by the
    estimated progress of running chunks (so the ETA moves smoothly)."""

    def __init__(self, total: int, initial: int, enabled: bool) -> None:
        self.bar = tqdm(total=total, initial=initial, unit="ep", desc="sweep", disable=not enabled,
                        smoothing=0.05, dynamic_ncols=True, mininterval=1.0,
                        bar_format="{l_bar}{bar}| {n:.0f}/{total} ep [{elapsed}<{remaining}, {rate_fmt}]")
        self.credit: dict[int, float] = {}
        self.sizes: dict[int, int] = {}

    def chunk(self, chunk: Chunk) -> None:
        self.sizes[chunk.index] = len(chunk.units)
        self.credit[chunk.index] = 0.0

    def advance(self, index: int, fraction: float) -> None:
        target = fraction * self.sizes[index]
        delta = target - self.credit[index]
        if delta > 0:
            self.credit[index] = target
            self.bar.update(delta)

    def close(self) -> None:
        self.bar.close()


def run_sweep(definition: SweepDefinition, results: str | Path, backend: str = "local",
              workers: int = 2, rows_per_chunk: int = 512, address: str | None = None,
              compile_policy: bool = True, threads_per_worker: int = 1, progress: bool = True,
              max_chunks: int | None = None,
              on_chunk: Callable[[ChunkResult], None] | None = None,
              repair_header: bool = False) -> SweepSummary:
    """Run (or resume) ``definition``, appending one record per finished episode to ``results``.

    Args:
        definition: The sweep.
        results: JSONL results file; created with a header, or resumed if it holds the same
            sweep (a different sweep's file, and records outside this sweep's plan, are
            refused, see :class:`ResultsStore`).
        backend: ``"local"`` or ``"ray"``.
        workers: Local worker processes (1 = this process), or Ray CPUs for a local instance.
        rows_per_chunk: Batch rows per chunk (each chunk is one batched env).
        address: Ray cluster address (``None``: start a local instance).
        compile_policy: ``torch.compile`` the PPO network in each worker.
        threads_per_worker: torch threads per worker (1 avoids OpenMP collapse under load).
        progress: Show a tqdm bar with an ETA.
        max_chunks: Stop after this many chunks (benchmarks, tests; 0 runs nothing).
        on_chunk: Called with each finished chunk's :class:`ChunkResult`.
        repair_header: Rebuild a damaged results header from this sweep's definition when
            the file's records carry this sweep's fingerprint (see :meth:`ResultsStore.open`).

    Returns:
        :class:`SweepSummary`.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose one of {BACKENDS}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    if max_chunks is not None and (isinstance(max_chunks, bool) or not isinstance(max_chunks, int)
                                   or max_chunks < 0):
        raise ValueError(f"max_chunks must be an int >= 0 or None, got {max_chunks!r}")
    start = time.perf_counter()
    fingerprint, info = sweep_fingerprint(definition)
    with ResultsStore.open(results, fingerprint, info, plan=RecordPlan.of(definition),
                           repair_header=repair_header) as store:
        skipped = len(store.done)
        chunks = plan_chunks(definition, store.done, rows_per_chunk, workers)
        if max_chunks is not None:
            chunks = chunks[:max_chunks]
        bar = _Progress(definition.total_episodes, skipped, progress)
        results_list: list[ChunkResult] = []

        def finished(result: ChunkResult) -> None:
            results_list.append(result)
            bar.advance(result.index, 1.0)
            if on_chunk is not None:
                on_chunk(result)

        for c in chunks:
            bar.chunk(c)
        complete = False
        try:
            if not chunks:
                pass
            elif backend == "ray":
                _run_ray(chunks, definition, store, bar, finished, workers, address, compile_policy,
                         threads_per_worker)
            elif workers == 1:
                _run_here(chunks, definition, store, bar, finished, compile_policy, threads_per_worker)
            else:
                _run_local(chunks, definition, store, bar, finished, workers, compile_policy,
                           threads_per_worker)
            complete = True
        finally:
            bar.close()
            fresh = store.records[len(store.records) - store.appended:]
            summary = SweepSummary(Path(results), definition.total_episodes, skipped, store.appended,
                                   len(results_list), time.perf_counter() - start,
                                   sum(int(r.get("decisions") or 0) for r in fresh),
                                   sum(r.wall_s for r in results_list))
            logger.info("%s%s", "" if complete else "interrupted: ", summary.describe())
    return summary


def _run_here(chunks: list[Chunk], definition: SweepDefinition, store: ResultsStore, bar: _Progress,
              finished: Callable[[ChunkResult], None], compile_policy: bool, threads: int) -> None:
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        scenario = scenario_of(definition)
        policy = build_policy(definition, _layout(definition, scenario), compile_policy)
        for c in chunks:
            result = run_chunk(c, definition, policy, store.append,
                               lambda f, i=c.index: bar.advance(i, f), scenario=scenario)
            finished(result)
    finally:
        torch.set_num_threads(previous)


def _run_local(chunks: list[Chunk], definition: SweepDefinition, store: ResultsStore, bar: _Progress,
               finished: Callable[[ChunkResult], None], workers: int, compile_policy: bool,
               threads: int) -> None:
    ctx = mp.get_context("spawn")
    channel = ctx.Queue()
    stop = ctx.Event()
    pool = ProcessPoolExecutor(max_workers=min(workers, len(chunks)), mp_context=ctx,
                               initializer=_worker_init,
                               initargs=(definition, compile_policy, threads, channel, stop, os.getpid()))
    pending: set[Future[ChunkResult]] = set()

    def drain(timeout: float) -> None:
        """Write queued records and progress; wait up to ``timeout`` s for the first item."""
        try:
            while True:
                kind, index, payload = channel.get(timeout=timeout)
                timeout = 0.0
                if kind == "records":
                    store.append(payload)
                else:
                    bar.advance(index, payload)
        except queue.Empty:
            return

    try:
        pending = {pool.submit(_worker_chunk, c) for c in chunks}
        while pending:
            drain(0.5)
            done, pending = wait(pending, timeout=0, return_when=FIRST_COMPLETED)
            for future in done:
                result = future.result()  # re-raises a worker's exception
                drain(0.2)  # the chunk's last records may still be in the queue
                finished(result)
        drain(0.2)
    finally:
        stop.set()  # running chunks abort within 64 steps; their finished rows are recorded
        for future in pending:
            future.cancel()
        pool.shutdown(wait=True, cancel_futures=True)
        drain(0.0)
        channel.close()


def _run_ray(chunks: list[Chunk], definition: SweepDefinition, store: ResultsStore, bar: _Progress,
             finished: Callable[[ChunkResult], None], workers: int, address: str | None,
             compile_policy: bool, threads: int) -> None:
    try:
        import ray
    except ImportError as exc:
        raise ImportError("--backend ray needs Ray: pip install 'uas-sep-env[ray]'") from exc
    started = not ray.is_initialized()
    if started:
        if address is None:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    try:
        remote = ray.remote(num_cpus=1, max_retries=2)(_ray_chunk)
        refs = {remote.remote(c, definition, compile_policy, threads): c for c in chunks}
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            for ref in ready:
                refs.pop(ref)
                result, records = ray.get(ref)
                store.append(records)
                finished(result)
    finally:
        if started:
            ray.shutdown()
