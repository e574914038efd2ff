"""A custom airspace: a scenario built in code, saved to TOML, loaded back, and flown.

Two 6 km routes crossing at right angles plus a merge, 30 flights over 10 minutes; the
rule-based and the hold-speed policies fly it under the Gymnasium env and through the
batched evaluator (paired seeds), with and without the observation filter.

Run::

    python examples/custom_scenario.py            # 10 episodes per setting
    python examples/custom_scenario.py --smoke    # 2 episodes (CI)
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import gymnasium as gym
import numpy as np
from uas_sep_env.baselines import HoldSpeed, RuleBasedPolicy

import uas_sep_env  # noqa: F401  (registers UASSep-v0)
from uas_sep_env.apps.evaluation import evaluate
from uas_sep_env.scenario import Route, Scenario, load_scenario
from uas_sep_env.stages.stack import StageStack

SCENARIO = Scenario(
    name="cross_and_merge",
    routes=(
        Route("west_east", ((-3000.0, 0.0), (3000.0, 0.0)), flights=12),
        Route("south_north", ((0.0, -3000.0), (0.0, 3000.0)), flights=12),
        Route("merge", ((-2500.0, -2500.0), (-500.0, 0.0), (3000.0, 0.0)), flights=6),
    ),
    spawn_window_s=600.0, min_spawn_spacing_m=150.0, time_limit_s=1500,
)


def to_toml(scenario: Scenario) -> str:
    """The scenario as a TOML file (the format load_scenario reads)."""
    lines = [f'name = "{scenario.name}"', f"spawn_window_s = {scenario.spawn_window_s}",
             f"min_spawn_spacing_m = {scenario.min_spawn_spacing_m}", f"time_limit_s = {scenario.time_limit_s}"]
    for route in scenario.routes:
        points = ", ".join(f"[{e}, {n}]" for e, n in route.waypoints)
        lines += ["", "[[routes]]", f'name = "{route.name}"', f"waypoints = [{points}]", f"flights = {route.flights}"]
    return "\n".join(lines) + "\n"


def main(episodes: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "cross_and_merge.toml"
        path.write_text(to_toml(SCENARIO))
        scenario = load_scenario(path)  # validated: unknown keys or bad values raise
    assert scenario == SCENARIO
    env = gym.make("UASSep-v0", scenario=scenario)
    obs, _ = env.reset(seed=0)
    policy = RuleBasedPolicy(env.unwrapped.layout)
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        if terminated or truncated:
            break
    print(f"{scenario.name}: {scenario.n_flights} flights; one Gymnasium episode with the rule-based policy: "
          f"{info['episode_stats']['nmac_count']} NMACs, {info['episode_stats']['time_s']:.0f} s")
    for name, pol in (("hold", HoldSpeed()), ("rule", RuleBasedPolicy(env.unwrapped.layout))):
        for stack in (StageStack(threat="adversarial", R=0.5),
                      StageStack(threat="adversarial", R=0.5, filter="observation", R_max=0.7)):
            result = evaluate(pol, episodes=episodes, seed=0, transforms=stack.transforms(), scenario=scenario,
                              progress=False)
            nmac = np.array([e.nmac_count for e in result.episodes])
            print(f"  {name:5s} {stack.label():40s} NMAC/episode {nmac.mean():5.2f}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true", help="2 episodes per setting")
    main(2 if parser.parse_args().smoke else 10)
