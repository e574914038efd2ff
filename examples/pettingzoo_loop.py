"""A PettingZoo loop: one agent per flight, under the paper's adversary and the CBF filter.

Live mode (agents appear when their flight spawns and leave when it arrives) with a random
policy, then fixed mode (every slot an agent from reset, zero rows until its flight spawns,
leaving when it arrives) with hold speed; both print the episode's NMAC figures. For
SuperSuit and SB3 see examples/supersuit_ppo.py.

Run::

    python examples/pettingzoo_loop.py            # one full episode per mode
    python examples/pettingzoo_loop.py --smoke    # 200 steps per mode (CI)
"""

from __future__ import annotations

import argparse

import numpy as np

from uas_sep_env.adapters.pettingzoo import parallel_env
from uas_sep_env.stages import make_filter, make_threat


def live(steps: int | None, seed: int) -> None:
    env = parallel_env(stages=(make_threat("adversarial", 0.5), make_filter("action", 0.7)))
    observations, infos = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    t, overrides, most = 0, 0, 0
    while env.agents and (steps is None or t < steps):
        actions = {agent: int(rng.integers(0, 3)) for agent in env.agents}  # your policy here
        observations, rewards, terminations, truncations, infos = env.step(actions)
        overrides += sum(int(info["cbf"]["overridden"]) for info in infos.values() if "cbf" in info)
        most = max(most, len(env.agents))
        t += 1
    nmac = next(iter(infos.values()))["nmac_count"] if infos else 0
    print(f"live mode: {t} steps, up to {most} agents at once, {nmac} NMACs, {overrides} commands overridden "
          "by the CBF filter")


def fixed(steps: int | None, seed: int) -> None:
    env = parallel_env(fixed_agents=True, stages=(make_threat("adversarial", 0.5),))
    observations, infos = env.reset(seed=seed)
    t, arrived = 0, 0
    while env.agents and (steps is None or t < steps):
        observations, rewards, terminations, truncations, infos = env.step({agent: 1 for agent in env.agents})
        arrived += sum(terminations.values())  # an arrival terminates exactly that agent
        t += 1
    flying = sum(bool(info["active"]) for info in infos.values())
    print(f"fixed mode: {len(env.possible_agents)} agents at reset, {arrived} arrived (terminated) and "
          f"{len(env.agents)} left after {t} steps, {flying} flying, "
          f"{next(iter(infos.values()))['nmac_count']} NMACs (hold speed)")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true", help="200 steps per mode")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    live(200 if args.smoke else None, args.seed)
    fixed(200 if args.smoke else None, args.seed)
