"""SuperSuit + Stable-Baselines3 PPO with parameter sharing: one SB3 env per flight slot.

PettingZoo's standard recipe for SB3 on a multi-agent env: SuperSuit's
``pettingzoo_env_to_vec_env_v1`` makes each agent one sub-env of a vector env and
``concat_vec_envs_v1`` concatenates copies of it, so a single ``PPO("MlpPolicy")`` -- one
network shared by every aircraft -- learns from every aircraft's ``Box(44)`` row and its own
reward. Under it, ``uas_sep_env.adapters.supersuit.markov_agents`` keeps every slot present and makes
each slot's episodes its flights (spawn to arrival or time limit; zero-row padding between
them, whose episodes return 0), and ``SeededSB3VecEnv`` gives SB3 its seeding (``PPO(seed=...)``).
Observations are divided by the layout's frozen scale (``parallel_env(scale_observations=True)``).

The trained model is saved as ``<out>.zip`` (SB3's format) with ``<out>.json`` (the settings
and the observation scale), and its actor as weights only (``<out>_actor.pt`` + ``.json``,
:mod:`uas_sep_env.baselines.row_mlp`), which is then evaluated with the package's batched
evaluator on seeds ``0 .. episodes-1`` of the default scenario (each flying aircraft's scaled
row through the shared network, arg-max action).

Run::

    python examples/supersuit_ppo.py --smoke             # seconds, on a small scenario (CI)
    python examples/supersuit_ppo.py --minutes 20         # a training run, then 100 episodes
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

SMOKE_ROUTES = (("we", ((-800.0, 0.0), (800.0, 0.0))), ("sn", ((0.0, -800.0), (0.0, 800.0))))


def smoke_scenario() -> Any:
    from uas_sep_env.scenario import Route, Scenario

    return Scenario(name="smoke", routes=tuple(Route(n, w, 3) for n, w in SMOKE_ROUTES), spawn_window_s=60.0,
                    min_spawn_spacing_m=150.0, time_limit_s=300)


def make_env(copies: int, seed: int, smoke: bool) -> tuple[Any, np.ndarray]:
    """The SuperSuit stack (``copies`` PettingZoo envs, one SB3 sub-env per flight slot) and
    the per-column scale its observations are divided by."""
    import supersuit as ss

    from uas_sep_env.adapters.pettingzoo import parallel_env
    from uas_sep_env.adapters.supersuit import SeededSB3VecEnv, markov_agents

    pz = parallel_env(scale_observations=True, **({"scenario": smoke_scenario()} if smoke else {}))
    venv = ss.pettingzoo_env_to_vec_env_v1(markov_agents(pz))
    venv = SeededSB3VecEnv(ss.concat_vec_envs_v1(venv, copies, base_class="gymnasium"))
    venv.seed(seed)  # copy c replays the PettingZoo env seeded seed + c
    return venv, pz.env.scale.vector(pz.layout)  # the frozen divisors (ScaleObservation's)


def export_actor(model: Any, path: Path, scale: np.ndarray) -> Any:
    """The shared actor (SB3 ``MlpPolicy``: ``policy_net`` then ``action_net``) as a weights-only
    row MLP (``<path>.pt`` + ``<path>.json``, :mod:`uas_sep_env.baselines.row_mlp`)."""
    from uas_sep_env.baselines.row_mlp import RowMLPPolicy, row_mlp

    body, head = model.policy.mlp_extractor.policy_net, model.policy.action_net
    hidden = [layer.out_features for layer in body if isinstance(layer, torch.nn.Linear)]
    network = row_mlp(body[0].in_features, hidden, "tanh")
    linears = [layer for layer in (*body, head) if isinstance(layer, torch.nn.Linear)]
    targets = [layer for layer in network if isinstance(layer, torch.nn.Linear)]
    for source, target in zip(linears, targets, strict=True):
        target.load_state_dict(source.state_dict())
    return RowMLPPolicy.save(path, network, hidden=hidden, activation="tanh", scale=scale,
                             source={"library": "stable-baselines3 + supersuit", "algorithm": "PPO"})


def train(args: argparse.Namespace) -> tuple[Any, Any, np.ndarray, float]:
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    venv, scale = make_env(1 if args.smoke else args.copies, args.seed, args.smoke)
    n_steps = 32 if args.smoke else args.n_steps
    model = PPO("MlpPolicy", venv, n_steps=n_steps, batch_size=min(args.batch_size, n_steps * venv.num_envs),
                n_epochs=args.epochs, learning_rate=args.lr, ent_coef=args.ent_coef, gamma=0.99,
                seed=args.seed, device="cpu", verbose=0)

    class Budget(BaseCallback):
        """Stops learning when the wall-clock budget is spent."""

        def __init__(self, seconds: float) -> None:
            super().__init__()
            self.deadline = time.monotonic() + seconds

        def _on_step(self) -> bool:
            return time.monotonic() < self.deadline

    start = time.monotonic()
    steps = 6 * 32 * 8 if args.smoke else 10**10
    model.learn(total_timesteps=steps, callback=Budget(1e9 if args.smoke else 60.0 * args.minutes))
    return model, venv, scale, time.monotonic() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true", help="a small scenario, a few rollouts, 1 episode")
    parser.add_argument("--minutes", type=float, default=20.0, help="wall-clock training budget")
    parser.add_argument("--copies", type=int, default=4, help="concatenated PettingZoo envs (65 sub-envs each)")
    parser.add_argument("--n-steps", type=int, default=128, help="rollout steps per sub-env")
    parser.add_argument("--batch-size", type=int, default=1040, help="a factor of n_steps x 65 x copies")
    parser.add_argument("--epochs", type=int, default=10)
    parser.add_argument("--lr", type=float, default=3e-4)
    parser.add_argument("--ent-coef", type=float, default=0.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("outputs/supersuit/ppo"))
    parser.add_argument("--episodes", type=int, default=100, help="evaluation episodes (seeds 0..)")
    args = parser.parse_args()
    torch.set_num_threads(1)

    model, venv, scale, wall = train(args)
    flights = len(model.ep_info_buffer)
    print(f"PPO (SuperSuit, {venv.num_envs} sub-envs): {model.num_timesteps} slot-steps in {wall:.0f} s "
          f"({model.num_timesteps / wall:.0f}/s); last {flights} flights' mean return "
          f"{np.mean([e['r'] for e in model.ep_info_buffer]) if flights else float('nan'):.3f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    model.save(str(args.out))
    meta = {"algorithm": "PPO", "policy": "MlpPolicy per aircraft (SuperSuit)", "observation_scale": scale.tolist(),
            "num_envs": venv.num_envs, "slot_steps": int(model.num_timesteps), "wall_time_s": wall,
            "seed": args.seed, "n_steps": args.n_steps, "batch_size": args.batch_size, "epochs": args.epochs,
            "lr": args.lr, "ent_coef": args.ent_coef}
    args.out.with_suffix(".json").write_text(json.dumps(meta, indent=2) + "\n")
    actor = export_actor(model, args.out.with_name(args.out.name + "_actor"), scale)
    print(f"saved {args.out.with_suffix('.zip')}, {args.out.with_suffix('.json')} and the actor {actor[0]}")

    from uas_sep_env.baselines.row_mlp import RowMLPPolicy

    from uas_sep_env.apps.evaluation import evaluate

    policy = RowMLPPolicy.load(actor[0])  # weights only: what `uas-sep` could fly without SB3
    result = evaluate(policy, episodes=1 if args.smoke else args.episodes, seed=0, progress=False,
                      name="supersuit-ppo", **({"scenario": smoke_scenario()} if args.smoke else {}))
    print(result.format_summary())


if __name__ == "__main__":
    main()
