"""Environment throughput: agent-steps per second (flying aircraft x steps / s).

Random actions on the default 65-flight scenario, over one full episode length of steps so
that spawn ramp-up, peak traffic and wind-down are all represented; batched envs auto-reset
rows whose episode ends. Prints a table; nothing here is asserted.

    python benchmarks/env_throughput.py [--batches 1 64 256 1024] [--steps 1450] [--device cpu]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch


def gym_single(steps: int, seed: int = 0) -> tuple[float, float]:
    """UASSep-v0 through ``gymnasium.make`` (with its default wrappers)."""
    import gymnasium as gym

    import uas_sep_env  # noqa: F401

    env = gym.make("UASSep-v0")
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    agent_steps = 0
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, info = env.step(rng.integers(0, 3, 65))
        agent_steps += int(info["acted"].sum())
        if terminated or truncated:
            env.reset()
    elapsed = time.perf_counter() - start
    return agent_steps / elapsed, steps / elapsed


def torchrl_batched(num_envs: int, steps: int, device: str, seed: int = 0) -> tuple[float, float]:
    """UASSepTorchEnv with ``step_and_maybe_reset`` (what collectors call)."""
    from uas_sep_env.envs.torchrl_env import UASSepTorchEnv

    env = UASSepTorchEnv(num_envs=num_envs, device=device, seed=seed)
    g = torch.Generator(device=device).manual_seed(seed)
    td = env.reset()
    agent_steps = 0
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    start = time.perf_counter()
    for _ in range(steps):
        td["agents", "action"] = torch.randint(0, 3, (num_envs, env.n_flights), generator=g, device=device)
        agent_steps += int(td["agents", "active"].sum())
        _, td = env.step_and_maybe_reset(td)
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    elapsed = time.perf_counter() - start
    return agent_steps / elapsed, steps / elapsed


def core_batched(num_envs: int, steps: int, device: str, seed: int = 0) -> tuple[float, float]:
    """The bare :class:`BatchedAirspace` (no TorchRL), auto-resetting finished rows."""
    from uas_sep_env.core import BatchedAirspace
    from uas_sep_env.scenario import default_scenario

    sim = BatchedAirspace(default_scenario(), num_envs=num_envs, device=device)
    sim.seed(seed)
    sim.reset()
    g = torch.Generator(device=device).manual_seed(seed)
    agent_steps = 0
    start = time.perf_counter()
    for _ in range(steps):
        r = sim.step(torch.randint(0, 3, (num_envs, sim.n_flights), generator=g, device=device))
        agent_steps += int(r.acted.sum())
        ended = r.terminated | r.truncated
        if bool(ended.any()):
            sim.reset(ended)
    elapsed = time.perf_counter() - start
    return agent_steps / elapsed, steps / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 64, 256, 1024])
    parser.add_argument("--steps", type=int, default=1450, help="steps per measurement")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, device {args.device}")
    print(f"{'env':<28}{'B':>6}{'agent-steps/s':>16}{'env-steps/s':>14}")
    rate, sps = gym_single(args.steps)
    print(f"{'UASSep-v0 (gymnasium.make)':<28}{1:>6}{rate:>16,.0f}{sps:>14,.0f}")
    for b in args.batches:
        rate, sps = torchrl_batched(b, args.steps, args.device)
        print(f"{'UASSepTorchEnv':<28}{b:>6}{rate:>16,.0f}{sps * b:>14,.0f}")
        rate, sps = core_batched(b, args.steps, args.device)
        print(f"{'BatchedAirspace (core)':<28}{b:>6}{rate:>16,.0f}{sps * b:>14,.0f}")


if __name__ == "__main__":
    main()
