"""Environment throughput: agent-steps per second (flying aircraft x steps / s).

Random actions on the default 65-flight scenario, over one full episode length of steps so
that spawn ramp-up, peak traffic and wind-down are all represented; batched envs auto-reset
rows whose episode ends. Prints a table with wall-clock throughput and throughput per
process CPU-second (the latter is less sensitive to other jobs on a shared machine).
Nothing here is asserted.

    python benchmarks/env_throughput.py [--batches 1 64 256 1024] [--steps 1450]
                                        [--device cpu] [--threads N]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch


def gym_single(steps: int, seed: int = 0) -> tuple[float, float, float]:
    """UASSep-v0 through ``gymnasium.make`` (with its default wrappers)."""
    import gymnasium as gym

    import uas_sep_env  # noqa: F401

    env = gym.make("UASSep-v0")
    rng = np.random.default_rng(seed)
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


def torchrl_batched(num_envs: int, steps: int, device: str, seed: int = 0) -> tuple[float, float, float]:
    """UASSepTorchEnv with ``step_and_maybe_reset`` (what collectors call)."""
    from uas_sep_env.envs.torchrl_env import UASSepTorchEnv

    env = UASSepTorchEnv(num_envs=num_envs, device=device, seed=seed)
    g = torch.Generator(device=device).manual_seed(seed)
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


def core_batched(num_envs: int, steps: int, device: str, seed: int = 0) -> tuple[float, float, float]:
    """The bare :class:`BatchedAirspace` (no TorchRL), auto-resetting finished rows."""
    from uas_sep_env.core import BatchedAirspace
    from uas_sep_env.scenario import default_scenario

    sim = BatchedAirspace(default_scenario(), num_envs=num_envs, device=device)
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
    args = parser.parse_args()
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, device {args.device}")
    print(f"{'env':<28}{'B':>6}{'agent-steps/s':>16}{'per CPU-s':>14}{'env-steps/s':>14}")

    def row(name: str, b: int, result: tuple[float, float, float]) -> None:
        rate, sps, per_cpu = result
        print(f"{name:<28}{b:>6}{rate:>16,.0f}{per_cpu:>14,.0f}{sps * b:>14,.0f}", flush=True)

    row("UASSep-v0 (gymnasium.make)", 1, gym_single(args.steps))
    for b in args.batches:
        row("UASSepTorchEnv", b, torchrl_batched(b, args.steps, args.device))
        row("BatchedAirspace (core)", b, core_batched(b, args.steps, args.device))


if __name__ == "__main__":
    main()
