"""Per-aircraft Stable-Baselines3 PPO: SB3's standard multi-agent recipe (parameter sharing,
one SB3 sub-env per aircraft) on the batched simulator.

Stock ``PPO("MlpPolicy")`` (SB3's default network: two hidden layers of 64, tanh, separate
actor and critic) on :func:`uas_sep_env.adapters.sb3.make_agent_vec_env`: ``--rows`` airspace episodes
(16 by default, so 16 x 65 = 1,040 sub-envs), each aircraft's own default reward
(``SeparationReward``), its flight as the episode, staggered row phases, the frozen
observation scale, in the ``--frame`` frame. Hyper-parameters (all others SB3's defaults):

    n_steps=64 (66,560 decisions a rollout), batch_size=8,320 (8 minibatches), n_epochs=4,
    learning_rate=3e-4, gamma=0.99, gae_lambda=0.95, clip_range=0.2, ent_coef=0.0

Training stops at ``--minutes`` of wall time; the model is saved with
:func:`uas_sep_env.adapters.sb3.save_model` as ``<out>.zip`` (frame, scale and network described in
plain JSON inside, so ``uas-sep evaluate --policy <out>.zip`` loads it without unpickling),
then flown on ``--episodes`` seeded episodes of the default scenario by the package's
evaluator (seeds 0, 1, ...; what ``uas-sep evaluate --policy <out>.zip --episodes N`` does).

Measured (docs/ecosystem.md, "Per-aircraft SB3"): the defaults below, 25 min on one thread of
this project's busy 2-core machine (45.7 M decisions), evaluate 1.71 NMAC/episode on seeds
0-99 [1.47, 1.95]; ``--frame ownship`` gave 4.79 [4.39, 5.19] on the same seed and budget.

Run::

    python examples/sb3_agent_ppo.py --smoke                    # seconds (CI)
    OMP_NUM_THREADS=1 python examples/sb3_agent_ppo.py --minutes 25 --out outputs/sb3_agent/ppo_world
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

HYPERPARAMETERS = {"n_steps": 64, "batch_size": 8_320, "n_epochs": 4, "learning_rate": 3e-4, "gamma": 0.99,
                   "gae_lambda": 0.95, "clip_range": 0.2, "ent_coef": 0.0}
SMOKE_HYPERPARAMETERS = {**HYPERPARAMETERS, "n_steps": 32, "batch_size": 256}


def smoke_scenario():  # type: ignore[no-untyped-def]
    """Two crossing 1 km routes, two flights each: a smoke run takes seconds."""
    from uas_sep_env.scenario import Route, Scenario

    return Scenario(name="smoke", routes=(Route("we", ((-500.0, 0.0), (500.0, 0.0)), 2),
                                          Route("sn", ((0.0, -500.0), (0.0, 500.0)), 2)),
                    spawn_window_s=40.0, min_spawn_spacing_m=150.0, time_limit_s=110)


def train(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    """Build the env and the model, learn for the budget; returns ``(model, env, record)``."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    from uas_sep_env.adapters.sb3 import make_agent_vec_env
    from uas_sep_env.reward import SeparationReward

    reward = SeparationReward(nmac_entry_penalty=args.nmac_entry_penalty, slow_flight_weight=args.slow_flight_weight)
    kwargs = {"scenario": smoke_scenario(), "reward_fn": reward} if args.smoke else {"reward_fn": reward}
    env = make_agent_vec_env(2 if args.smoke else args.rows, seed=args.seed, frame=args.frame, **kwargs)
    hyper = {**(SMOKE_HYPERPARAMETERS if args.smoke else HYPERPARAMETERS), "n_epochs": args.epochs}
    model = PPO("MlpPolicy", env, seed=args.seed, device="cpu", verbose=0, **hyper)

    class Budget(BaseCallback):
        """Stops at the wall-clock budget; prints the mean flight return and cost of SB3's
        episode buffer (its last 100 flights) about once a minute."""

        def __init__(self, seconds: float) -> None:
            super().__init__()
            self.start = time.monotonic()
            self.deadline, self.next_print = self.start + seconds, self.start + 60.0

        def _on_step(self) -> bool:
            return time.monotonic() < self.deadline

        def _on_rollout_end(self) -> None:
            now = time.monotonic()
            if now >= self.next_print and self.model.ep_info_buffer:
                flights = list(self.model.ep_info_buffer)
                ret = sum(f["r"] for f in flights) / len(flights)
                cost = sum(f["cost"] for f in flights) / len(flights)
                print(f"{now - self.start:6.0f} s  {self.num_timesteps:>11,} decisions  flight return {ret:7.3f}"
                      f"  flight cost {cost:.4f}", flush=True)
                self.next_print = now + 60.0

    start = time.monotonic()
    steps = 4 * env.num_envs * hyper["n_steps"] if args.smoke else 10**12
    model.learn(total_timesteps=steps, callback=Budget(1e9 if args.smoke else 60.0 * args.minutes))
    wall = time.monotonic() - start
    record = {"decisions": int(model.num_timesteps), "wall_time_s": round(wall, 1), "rows": env.num_rows,
              "frame": args.frame, "seed": args.seed, "hyperparameters": hyper, "torch_threads": 1,
              "reward": {"nmac_entry_penalty": args.nmac_entry_penalty, "slow_flight_weight": args.slow_flight_weight}}
    print(f"PPO: {model.num_timesteps:,} aircraft decisions in {wall:.0f} s ({model.num_timesteps / wall:,.0f}/s)")
    return model, env, record


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true", help="a few thousand decisions on a tiny scenario")
    parser.add_argument("--minutes", type=float, default=25.0, help="wall-clock training budget")
    parser.add_argument("--rows", type=int, default=16, help="airspace episodes stepped together")
    parser.add_argument("--frame", choices=("world", "ownship"), default="world")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--epochs", type=int, default=HYPERPARAMETERS["n_epochs"], help="PPO's n_epochs")
    parser.add_argument("--nmac-entry-penalty", type=float, default=0.0,
                        help="SeparationReward's one-off penalty when an NMAC begins (default reward: 0)")
    parser.add_argument("--slow-flight-weight", type=float, default=0.0,
                        help="SeparationReward's below-cruise penalty weight (default reward: 0)")
    parser.add_argument("--out", type=Path, default=Path("outputs/sb3_agent/ppo"))
    parser.add_argument("--episodes", type=int, default=100, help="evaluation episodes (seeds 0..)")
    args = parser.parse_args()
    torch.set_num_threads(1)

    from uas_sep_env.adapters.sb3 import load_sb3_policy, save_model

    model, env, record = train(args)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    path = save_model(model, args.out, env, training=record)
    print(f"saved {path}: {json.dumps(record)}")
    from uas_sep_env.apps.evaluation import evaluate

    policy = load_sb3_policy(path, env.layout)  # read back as data, as the CLI does
    if args.smoke:
        result = evaluate(policy, episodes=2, seed=0, scenario=smoke_scenario(), name="sb3-agent-ppo")
    else:
        result = evaluate(policy, episodes=args.episodes, seed=0, name="sb3-agent-ppo", num_envs=50)
    print(result.format_summary())


if __name__ == "__main__":
    main()
