"""Per-aircraft Stable-Baselines3 DQN: SB3's standard multi-agent recipe (parameter sharing,
one SB3 sub-env per aircraft) on the batched simulator, with SB3's off-policy Q-learner.

Stock ``DQN("MlpPolicy")`` (SB3's default Q-network: two hidden layers of 64, ReLU) on
:func:`uas_sep_env.adapters.sb3.make_agent_vec_env`, the same env as ``examples/sb3_agent_ppo.py``:
``--rows`` airspace episodes (16 by default, so 16 x 65 = 1,040 sub-envs), each aircraft's
own default reward (``SeparationReward``), its flight as the episode, staggered row phases,
the frozen observation scale, the world frame. Hyper-parameters (all others SB3's
defaults; why each: docs/ecosystem.md, "Per-aircraft SB3" > "SB3 DQN"):

    buffer_size=2,000,000 transitions, learning_starts=104,000 (100 vector steps),
    train_freq=1 vector step (1,040 transitions), gradient_steps=4, batch_size=1,024,
    learning_rate=2.5e-4, gamma=0.99, n_steps=3 (SB3's n-step returns),
    target_update_interval=260,000 transitions (every 250 vector steps = 1,000 updates),
    exploration 1.0 -> 0.02 over the first 6 M decisions (--explore-decisions), max_grad_norm=10

Training stops at ``--minutes`` of wall time, or after ``--decisions`` aircraft decisions
(SB3's ``total_timesteps``; the default is more than this machine steps in 25 min) if that
comes first; epsilon anneals over a fixed number of decisions whatever the budget (SB3's
``exploration_fraction`` is set to ``--explore-decisions / --decisions``). The model is
saved with :func:`uas_sep_env.adapters.sb3.save_model` as ``<out>.zip`` (frame, scale and Q-network
described in plain JSON inside, so ``uas-sep evaluate --policy <out>.zip`` loads it without
unpickling and acts greedily), then flown on ``--episodes`` seeded episodes of the default
scenario by the package's evaluator (seeds 0, 1, ...; what ``uas-sep evaluate --policy
<out>.zip --episodes N`` does; 0 skips it).

Measured (docs/ecosystem.md; the "SB3 DQN per-aircraft" leaderboard row): these defaults,
25 min on one thread of this project's busy 2-core machine (111.0 M decisions), evaluate
0.91 [0.72, 1.10] NMAC/episode on seeds 0-99 at +25.0 % delay.

Run::

    python examples/sb3_agent_dqn.py --smoke                    # seconds (CI)
    OMP_NUM_THREADS=1 python examples/sb3_agent_dqn.py --minutes 25 --out outputs/sb3_agent/dqn
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

HYPERPARAMETERS = {"buffer_size": 2_000_000, "learning_starts": 104_000, "train_freq": 1, "gradient_steps": 4,
                   "batch_size": 1_024, "learning_rate": 2.5e-4, "gamma": 0.99, "n_steps": 3,
                   "target_update_interval": 260_000,
                   "exploration_initial_eps": 1.0, "exploration_final_eps": 0.02, "max_grad_norm": 10.0}
SMOKE_HYPERPARAMETERS = {**HYPERPARAMETERS, "buffer_size": 20_000, "learning_starts": 1_000, "batch_size": 64,
                         "target_update_interval": 2_000}
DECISIONS = 500_000_000
"""Default ``total_timesteps``: far more than 25 min of this machine's throughput (the
documented run: 111 M decisions, 74 k/s on one loaded thread), so the wall clock ends it."""
EXPLORE_DECISIONS = 6_000_000
"""Decisions over which ε anneals from 1.0 to 0.02 (a few minutes here)."""


def smoke_scenario():  # type: ignore[no-untyped-def]
    """Two crossing 1 km routes, two flights each: a smoke run takes seconds."""
    from uas_sep_env.scenario import Route, Scenario

    return Scenario(name="smoke", routes=(Route("we", ((-500.0, 0.0), (500.0, 0.0)), 2),
                                          Route("sn", ((0.0, -500.0), (0.0, 500.0)), 2)),
                    spawn_window_s=40.0, min_spawn_spacing_m=150.0, time_limit_s=110)


def budget_callback(seconds: float):  # type: ignore[no-untyped-def]
    """An SB3 callback that stops at the wall-clock budget and prints, about once a minute, the
    mean flight return and cost of SB3's episode buffer (its last 100 flights) and epsilon."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Budget(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.start = time.monotonic()
            self.deadline, self.next_print = self.start + seconds, self.start + 60.0

        def _on_step(self) -> bool:
            now = time.monotonic()
            if now >= self.next_print and self.model.ep_info_buffer:
                flights = list(self.model.ep_info_buffer)
                ret = sum(f["r"] for f in flights) / len(flights)
                cost = sum(f["cost"] for f in flights) / len(flights)
                print(f"{now - self.start:6.0f} s  {self.num_timesteps:>11,} decisions  flight return {ret:7.3f}"
                      f"  flight cost {cost:.4f}  epsilon {self.model.exploration_rate:.3f}"
                      f"  updates {self.model._n_updates:,}", flush=True)
                self.next_print = now + 60.0
            return now < self.deadline

    return Budget()


def train(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    """Build the env and the model, learn for the budget; returns ``(model, env, record)``."""
    from stable_baselines3 import DQN

    from uas_sep_env.adapters.sb3 import make_agent_vec_env

    kwargs = {"scenario": smoke_scenario()} if args.smoke else {}
    env = make_agent_vec_env(2 if args.smoke else args.rows, seed=args.seed, **kwargs)
    decisions, explore = (6_000, 600) if args.smoke else (args.decisions, args.explore_decisions)
    if not 0 < explore <= decisions:
        raise ValueError(f"--explore-decisions must be in (0, --decisions = {decisions}], got {explore}")
    hyper = {**(SMOKE_HYPERPARAMETERS if args.smoke else HYPERPARAMETERS), "learning_rate": args.learning_rate,
             "exploration_fraction": explore / decisions}
    model = DQN("MlpPolicy", env, seed=args.seed, device="cpu", verbose=0, **hyper)
    start = time.monotonic()
    model.learn(total_timesteps=decisions, callback=budget_callback(1e9 if args.smoke else 60.0 * args.minutes),
                log_interval=None)
    wall = time.monotonic() - start
    record = {"decisions": int(model.num_timesteps), "planned_decisions": int(decisions),
              "gradient_updates": int(model._n_updates), "wall_time_s": round(wall, 1), "rows": env.num_rows,
              "frame": env.frame, "seed": args.seed, "hyperparameters": hyper, "torch_threads": 1,
              "reward": "SeparationReward()"}
    print(f"DQN: {model.num_timesteps:,} aircraft decisions, {model._n_updates:,} gradient updates in {wall:.0f} s "
          f"({model.num_timesteps / wall:,.0f} decisions/s)")
    return model, env, record


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true", help="a few thousand decisions on a tiny scenario")
    parser.add_argument("--minutes", type=float, default=25.0, help="wall-clock training budget")
    parser.add_argument("--decisions", type=int, default=DECISIONS,
                        help="SB3 total_timesteps (aircraft decisions), a cap beside --minutes")
    parser.add_argument("--explore-decisions", type=int, default=EXPLORE_DECISIONS,
                        help="decisions over which epsilon anneals from 1.0 to 0.02")
    parser.add_argument("--rows", type=int, default=16, help="airspace episodes stepped together")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--learning-rate", type=float, default=HYPERPARAMETERS["learning_rate"])
    parser.add_argument("--out", type=Path, default=Path("outputs/sb3_agent/dqn"))
    parser.add_argument("--episodes", type=int, default=100, help="evaluation episodes (seeds 0..); 0: none")
    args = parser.parse_args()
    torch.set_num_threads(1)

    from uas_sep_env.adapters.sb3 import load_sb3_policy, save_model

    model, env, record = train(args)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    path = save_model(model, args.out, env, training=record)
    print(f"saved {path}: {json.dumps(record)}")
    if args.episodes <= 0 and not args.smoke:
        return
    from uas_sep_env.apps.evaluation import evaluate

    policy = load_sb3_policy(path, env.layout)  # read back as data, as the CLI does
    if args.smoke:
        result = evaluate(policy, episodes=2, seed=0, scenario=smoke_scenario(), name="sb3-agent-dqn")
    else:
        result = evaluate(policy, episodes=args.episodes, seed=0, name="sb3-agent-dqn", num_envs=50)
    print(result.format_summary())


if __name__ == "__main__":
    main()
