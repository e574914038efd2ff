"""Environment throughput: agent-steps per second (flying aircraft x steps / s).

Random actions on the default 65-flight scenario, over one full episode length of steps so
that spawn ramp-up, peak traffic and wind-down are all represented; batched envs auto-reset
rows whose episode ends. Every env takes one untimed warm-up step first (it loads the
compiled kernels from numba's cache, ~15 ms once per process), as the BlueSky core does.
Each row is measured ``--repeats`` times and the fastest run is printed (the one least
disturbed by other jobs on a shared machine), with its wall-clock throughput and its
throughput per process CPU-second.
Nothing here is asserted.

    python benchmarks/env_throughput.py [--batches 1 64 256 1024] [--steps 1450]
                                        [--device cpu|cuda] [--threads N]
                                        [--flights 65 130] [--bluesky] [--repeats 3]

``--flights`` repeats the batched rows on the default routes with that many flights per
episode over the same spawn window (traffic density; the spawn window holds at most ~130).
``--bluesky`` also times the BlueSky simulator core (the simulator the paper used; install
``bluesky-simulator``, e.g. ``pip install 'uas-sep-env[bluesky]'``) at 30 aircraft, DT 1 s,
state-based conflict detection on and no resolution, in a child process of its own before
the envs are timed, and prints each env's ratio to it.
With ``--device cuda`` (and CUDA present) the batched rows run on the GPU.
"""

from __future__ import annotations

import argparse
import functools
import time
from typing import Any

import numpy as np
import torch


def gym_single(steps: int, seed: int = 0) -> tuple[float, float, float]:
    """UASSep-v0 through ``gymnasium.make`` (with its default wrappers)."""
    import gymnasium as gym

    import uas_sep_env  # noqa: F401

    env = gym.make("UASSep-v0")
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    env.step(env.action_space.sample())  # warm-up: loads the compiled kernels (~15 ms, once)
    env.reset(seed=seed)
    agent_steps = 0
    start, cpu = time.perf_counter(), time.process_time()
    for _ in range(steps):
        _, _, terminated, truncated, info = env.step(rng.integers(0, 3, 65))
        agent_steps += int(info["acted"].sum())
        if terminated or truncated:
            env.reset()
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
    return agent_steps / elapsed, steps / elapsed, agent_steps / cpu


def torchrl_batched(num_envs: int, steps: int, device: str, seed: int = 0,
                    flights: int | None = None) -> tuple[float, float, float]:
    """UASSepTorchEnv with ``step_and_maybe_reset`` (what collectors call)."""
    from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv

    env = UASSepTorchEnv(num_envs=num_envs, device=device, seed=seed, scenario=_scenario(flights))
    g = torch.Generator(device=device).manual_seed(seed)
    td = env.reset()
    td["agents", "action"] = torch.ones(num_envs, env.n_flights, dtype=torch.long, device=device)
    env.step(td)  # warm-up: loads the compiled kernels (~15 ms, once)
    td = env.reset()
    agent_steps = 0
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    start, cpu = time.perf_counter(), time.process_time()
    for _ in range(steps):
        td["agents", "action"] = torch.randint(0, 3, (num_envs, env.n_flights), generator=g, device=device)
        agent_steps += int(td["agents", "active"].sum())
        _, td = env.step_and_maybe_reset(td)
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
    return agent_steps / elapsed, steps / elapsed, agent_steps / cpu


def _scenario(flights: int | None) -> Any:
    from uas_sep_env.scenario import default_scenario
    from uas_sep_env.scenario_density import with_flights

    return default_scenario() if flights is None else with_flights(default_scenario(), flights)


def bluesky_core(steps: int, n_aircraft: int = 30, seed: int = 0) -> tuple[float, float, float] | None:
    """The BlueSky core (``None`` when ``bluesky`` is not installed): ``n_aircraft`` random
    aircraft around one point, DT 1 s, conflict detection on, resolution off."""
    try:
        import bluesky as bs
    except ImportError:
        return None
    bs.init(mode="sim", detached=True)
    for command in ("DT 1", "ASAS ON", "RESO OFF"):
        bs.stack.stack(command)
    bs.sim.step()
    rng = np.random.default_rng(seed)
    for i in range(n_aircraft):
        bs.traf.cre(f"U{i}", "M600", 52.0 + rng.uniform(-0.05, 0.05), 4.0 + rng.uniform(-0.05, 0.05),
                    rng.uniform(0, 360), 100.0, 40.0)
    bs.sim.step()
    start, cpu = time.perf_counter(), time.process_time()
    for _ in range(steps):
        bs.sim.step()
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
    return n_aircraft * steps / elapsed, steps / elapsed, n_aircraft * steps / cpu


def _best(repeats: int, measure: Any, *args: Any, **kwargs: Any) -> Any:
    """The fastest of ``repeats`` calls of ``measure`` (by agent-steps/s; ``None`` if it
    returns ``None``, as the BlueSky core without BlueSky)."""
    results = [measure(*args, **kwargs) for _ in range(max(repeats, 1))]
    return None if results[0] is None else max(results, key=lambda r: r[0])


def _in_child_process(fn: Any, *args: Any) -> Any:
    """``fn(*args)`` in a fresh Python process (run to completion before anything else is
    timed). BlueSky's import loads its navigation database and plugins into the process,
    which slowed the envs timed after it in the same process by ~6 %."""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    with ProcessPoolExecutor(1, mp_context=get_context("spawn")) as pool:
        return pool.submit(fn, *args).result()


def core_batched(num_envs: int, steps: int, device: str, seed: int = 0,
                 flights: int | None = None) -> tuple[float, float, float]:
    """The bare :class:`BatchedAirspace` (no TorchRL), auto-resetting finished rows."""
    from uas_sep_env.simulator.core import BatchedAirspace

    sim = BatchedAirspace(_scenario(flights), num_envs=num_envs, device=device)
    sim.seed(seed)
    sim.reset()
    sim.step(torch.ones(num_envs, sim.n_flights, dtype=torch.long, device=device))  # warm-up, as above
    sim.seed(seed)
    sim.reset()
    g = torch.Generator(device=device).manual_seed(seed)
    agent_steps = 0
    start, cpu = time.perf_counter(), time.process_time()
    for _ in range(steps):
        r = sim.step(torch.randint(0, 3, (num_envs, sim.n_flights), generator=g, device=device))
        agent_steps += int(r.acted.sum())
        ended = r.terminated | r.truncated
        if bool(ended.any()):
            sim.reset(ended)
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
    return agent_steps / elapsed, steps / elapsed, agent_steps / cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 64, 256, 1024])
    parser.add_argument("--steps", type=int, default=1450, help="steps per measurement")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    parser.add_argument("--flights", type=int, nargs="+", default=[65], help="flights per episode (density)")
    parser.add_argument("--bluesky", action="store_true", help="also time the BlueSky core (if installed)")
    parser.add_argument("--repeats", type=int, default=3,
                        help="measurements per row; the fastest is reported (the least disturbed by "
                             "other jobs on a shared machine), for every row alike")
    args = parser.parse_args()
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        raise SystemExit("--device cuda: CUDA is not available on this machine")
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, device {args.device}")
    reference = _best(args.repeats, _in_child_process, bluesky_core, args.steps) if args.bluesky else None
    if args.bluesky and reference is None:
        print("BlueSky is not installed (pip install bluesky-simulator): no ratio")
    print(f"{'env':<28}{'flights':>8}{'B':>6}{'agent-steps/s':>16}{'per CPU-s':>14}{'env-steps/s':>14}"
          + (f"{'x BlueSky':>11}" if reference else ""))

    def row(name: str, flights: int | str, b: int, result: tuple[float, float, float]) -> None:
        rate, sps, per_cpu = result
        ratio = f"{rate / reference[0]:>11.1f}" if reference else ""
        print(f"{name:<28}{flights!s:>8}{b:>6}{rate:>16,.0f}{per_cpu:>14,.0f}{sps * b:>14,.0f}{ratio}", flush=True)

    if reference:
        row("BlueSky core (30 aircraft)", 30, 1, reference)
    best = functools.partial(_best, args.repeats)
    row("UASSep-v0 (gymnasium.make)", 65, 1, best(gym_single, args.steps))
    for flights in args.flights:
        for b in args.batches:
            row("UASSepTorchEnv", flights, b, best(torchrl_batched, b, args.steps, args.device, flights=flights))
            row("BatchedAirspace (core)", flights, b,
                best(core_batched, b, args.steps, args.device, flights=flights))


if __name__ == "__main__":
    main()
