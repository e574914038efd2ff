"""Stable-Baselines3 PPO and MaskablePPO on the joint adapter (the whole airspace as one agent).

For SB3's standard multi-agent recipe -- one shared policy, one SB3 sub-env per aircraft --
see ``examples/sb3_agent_ppo.py`` (:func:`uas_sep_env.adapters.sb3.make_agent_vec_env`).

The policy is SB3's ``MultiInputPolicy``: one network over the whole ``UASSep-v0``
observation (all flight slots) with a ``MultiDiscrete`` action, trained on
``uas_sep_env.adapters.sb3.make_vec_env`` -- the batched simulator with the paper's adversary and a
filter stack, observations scaled to [-1, 1] for the MLP, SB3's same-step autoreset. With
``--masked``, sb3-contrib's MaskablePPO uses ``env.action_masks()`` so aircraft not flying
only hold. The trained model is saved as ``<out>.zip`` with a ``<out>.json`` of its settings
(what ``uas-sep evaluate --policy <out>.zip`` and ``uas-sep benchmark`` need), then
evaluated on seeded episodes of the default scenario with the package's evaluator.

Run::

    python examples/sb3_ppo.py --smoke                     # a few hundred steps (CI)
    python examples/sb3_ppo.py --minutes 40 --num-envs 32  # the leaderboard's SB3 PPO
    python examples/sb3_ppo.py --masked --minutes 10
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true", help="a few hundred steps, no evaluation")
    parser.add_argument("--masked", action="store_true", help="MaskablePPO with action masks")
    parser.add_argument("--minutes", type=float, default=40.0, help="wall-clock training budget")
    parser.add_argument("--num-envs", type=int, default=32)
    parser.add_argument("--R", type=float, default=0.0, help="adversarial degradation while training")
    parser.add_argument("--filter", default="none", help="safety filter while training")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("outputs/sb3/ppo"))
    parser.add_argument("--episodes", type=int, default=20, help="evaluation episodes (seeds 0..)")
    args = parser.parse_args()
    torch.set_num_threads(1)

    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    from uas_sep_env.adapters.sb3 import make_vec_env
    from uas_sep_env.scenario import Route, Scenario

    kwargs = {}
    if args.smoke:  # a small crossing scenario keeps the smoke run to seconds
        kwargs["scenario"] = Scenario(name="smoke", routes=(Route("we", ((-800.0, 0.0), (800.0, 0.0)), 3),
                                                            Route("sn", ((0.0, -800.0), (0.0, 800.0)), 3)),
                                      spawn_window_s=60.0, min_spawn_spacing_m=150.0, time_limit_s=300)
    env = make_vec_env(4 if args.smoke else args.num_envs, seed=args.seed, R=args.R, filter=args.filter,
                       scale_observations=True, **kwargs)
    algorithm = "MaskablePPO" if args.masked else "PPO"
    if args.masked:
        from sb3_contrib import MaskablePPO

        model = MaskablePPO("MultiInputPolicy", env, n_steps=64 if args.smoke else 256, batch_size=256,
                            learning_rate=3e-4, gamma=0.99, seed=args.seed, device="cpu", verbose=0)
    else:
        model = PPO("MultiInputPolicy", env, n_steps=64 if args.smoke else 256, batch_size=256,
                    learning_rate=3e-4, gamma=0.99, seed=args.seed, device="cpu", verbose=0)

    class Budget(BaseCallback):
        """Stops learning when the wall-clock budget is spent."""

        def __init__(self, seconds: float) -> None:
            super().__init__()
            self.deadline = time.monotonic() + seconds

        def _on_step(self) -> bool:
            return time.monotonic() < self.deadline

    start = time.monotonic()
    steps = 512 if args.smoke else 10**9
    model.learn(total_timesteps=steps, callback=Budget(1e9 if args.smoke else 60.0 * args.minutes))
    wall = time.monotonic() - start
    print(f"{algorithm}: {model.num_timesteps} env-steps in {wall:.0f} s ({model.num_timesteps / wall:.0f}/s)")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    model.save(str(args.out))
    scale = env.get_attr("_divisors")[0].tolist()  # what training divided by (the frozen scale)
    meta = {"algorithm": algorithm, "observation_scale": scale, "num_envs": env.num_envs,
            "env_steps": int(model.num_timesteps), "wall_time_s": wall, "train_R": args.R,
            "train_filter": args.filter, "seed": args.seed}
    args.out.with_suffix(".json").write_text(json.dumps(meta, indent=2) + "\n")
    print(f"saved {args.out.with_suffix('.zip')} and {args.out.with_suffix('.json')}")
    if args.smoke:
        return
    from uas_sep_env import UASSepTorchEnv
    from uas_sep_env.adapters.sb3 import SB3Policy
    from uas_sep_env.apps.evaluation import evaluate

    layout = UASSepTorchEnv(num_envs=1).layout
    policy = SB3Policy.load(str(args.out.with_suffix(".zip")), layout=layout)
    result = evaluate(policy, episodes=args.episodes, seed=0, name=algorithm)
    print(result.format_summary())


if __name__ == "__main__":
    main()
