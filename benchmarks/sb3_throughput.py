"""Stable-Baselines3 PPO ``learn`` throughput: the batched vector env vs single envs.

Three ways to feed SB3's ``PPO("MultiInputPolicy")`` the same filter stack (adversarial
degradation at ``R``, then the CBF action filter at ``R_max``):

* ``SB3VecEnv`` over the batched vector env (:func:`uas_sep_env.adapters.sb3.make_vec_env`),
  ``--num-envs`` sub-envs, one simulator step for all;
* SB3's ``DummyVecEnv`` of ``--num-envs`` single ``UASSep-v0`` stacks (a Python loop);
* ``DummyVecEnv`` of one single ``UASSep-v0`` stack.

Each learns ``--timesteps`` env-steps (an env-step is one sub-env advancing one second)
with the same PPO settings from a seeded start; the figure is env-steps per second of
wall time inside ``learn`` (rollouts and updates), after construction.

Usage::

    python benchmarks/sb3_throughput.py                  # 16 sub-envs, 4096 env-steps
    python benchmarks/sb3_throughput.py --num-envs 64 --timesteps 16384
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import gymnasium as gym
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv
from uas_sep_env.wrappers import CBFActionFilter, GNSSDegradation

import uas_sep_env  # noqa: F401  (registers UASSep-v0)
from uas_sep_env.adapters.sb3 import make_vec_env


def single_stack(R: float, R_max: float) -> Callable[[], gym.Env]:
    return lambda: Monitor(CBFActionFilter(GNSSDegradation(gym.make("UASSep-v0"), R=R), R_max=R_max))


def learn_rate(env: VecEnv, timesteps: int, n_steps: int) -> float:
    """Env-steps per second of ``PPO.learn`` on ``env``."""
    model = PPO("MultiInputPolicy", env, n_steps=n_steps, batch_size=256, n_epochs=2, seed=0, device="cpu")
    start = time.perf_counter()
    model.learn(total_timesteps=timesteps)
    return model.num_timesteps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--timesteps", type=int, default=4096)
    parser.add_argument("--R", type=float, default=0.5)
    parser.add_argument("--R-max", type=float, default=0.7)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    n = args.num_envs
    rollout = max(args.timesteps // (2 * n), 1)  # two rollouts per run for the batched envs
    rates = {
        f"SB3VecEnv, batched ({n} sub-envs)": learn_rate(
            make_vec_env(n, seed=0, R=args.R, filter="action", R_max=args.R_max), args.timesteps, rollout),
        f"DummyVecEnv of {n} single envs": learn_rate(
            DummyVecEnv([single_stack(args.R, args.R_max)] * n), args.timesteps, rollout),
        "DummyVecEnv of 1 single env": learn_rate(
            DummyVecEnv([single_stack(args.R, args.R_max)]), args.timesteps, max(args.timesteps // 2, 1)),
    }
    print(f"torch {torch.__version__}, {args.threads} thread(s), PPO MultiInputPolicy, {args.timesteps} "
          f"env-steps, stack: adversarial R={args.R} + CBF action filter R_max={args.R_max}")
    base = rates["DummyVecEnv of 1 single env"]
    for name, rate in rates.items():
        print(f"{name:40s} {rate:8.0f} env-steps/s  ({rate / base:.1f}x)")


if __name__ == "__main__":
    main()
