"""Ray RLlib PPO, multi-agent with one shared policy, on the PettingZoo env -- on a local Ray
cluster or, unchanged, on a multi-node one.

RLlib's multi-agent recipe: ``.multi_agent(policies={"shared"}, policy_mapping_fn=...)`` maps
every aircraft to one RLModule, so the network is shared and each aircraft's trajectory and
reward are its own; ``uas_sep_env.adapters.rllib.UASSepMultiAgentEnv`` runs the live PettingZoo env,
so an agent's episode is exactly its flight (spawn to arrival, or to the time limit).
Observations are divided by the layout's scale (``scale_observations``). RLlib's new API stack
(RLModule, Learner, EnvRunner) does the rest: env runners sample, the learner updates.

Cluster: without ``--address`` the script starts a local Ray instance with ``--num-cpus``
CPUs. On a cluster, start Ray on each machine (``ray start --head`` on one,
``ray start --address=<head-ip>:6379`` on the others), then run this same script on a
machine of the cluster with ``--address auto`` (or set ``RAY_ADDRESS``) and more env runners
(``--num-env-runners 32``): RLlib places the runners on the cluster's CPUs, nothing else
changes. Every machine needs this package and the RLlib venv's pins (tools/rllib_venv.sh).

Outputs: the shared actor as weights only (``<out>_actor.pt`` + ``.json``, the format of
``uas_sep_env.baselines.row_mlp``, flown without Ray), evaluated with the package's batched
evaluator on seeds ``0 .. episodes-1``; ``--checkpoint`` also writes RLlib's own checkpoint
(pickle-based; for resuming with RLlib only, never read by the package).

Run (in the RLlib venv: ``bash tools/rllib_venv.sh``)::

    .venv-rllib/bin/python examples/rllib_ppo.py --smoke            # seconds (tests/adapters/test_rllib.py)
    .venv-rllib/bin/python examples/rllib_ppo.py --minutes 20       # a local run, then 100 episodes
    .venv-rllib/bin/python examples/rllib_ppo.py --address auto --num-env-runners 32 --minutes 20
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import torch

SMOKE_ROUTES = (("we", ((-800.0, 0.0), (800.0, 0.0))), ("sn", ((0.0, -800.0), (0.0, 800.0))))


def smoke_scenario() -> Any:
    from uas_sep_env.scenario import Route, Scenario

    return Scenario(name="smoke", routes=tuple(Route(n, w, 3) for n, w in SMOKE_ROUTES), spawn_window_s=60.0,
                    min_spawn_spacing_m=150.0, time_limit_s=300)


def env_config(args: argparse.Namespace) -> dict[str, Any]:
    """RLlib's ``env_config``: keyword arguments of ``uas_sep_env.adapters.pettingzoo.parallel_env``."""
    return {"scale_observations": True, **({"scenario": smoke_scenario()} if args.smoke else {})}


def make_config(args: argparse.Namespace) -> Any:
    """The PPO config: the env, one module shared by every aircraft, the sampling and update sizes."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.tune.registry import register_env

    from uas_sep_env.adapters.rllib import SHARED, UASSepMultiAgentEnv

    register_env("uas_sep", lambda config: UASSepMultiAgentEnv(config))
    model = DefaultModelConfig(fcnet_hiddens=list(args.hidden), fcnet_activation="tanh", vf_share_layers=False)
    return (PPOConfig()
            .environment("uas_sep", env_config=env_config(args))
            .multi_agent(policies={SHARED}, policy_mapping_fn=lambda agent_id, episode, **kwargs: SHARED)
            .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={SHARED: RLModuleSpec(model_config=model)}))
            .env_runners(num_env_runners=args.num_env_runners, num_envs_per_env_runner=1,
                         rollout_fragment_length="auto")
            .learners(num_learners=0)
            .training(train_batch_size_per_learner=args.train_batch, minibatch_size=args.minibatch,
                      num_epochs=args.epochs, lr=args.lr, gamma=0.99, lambda_=0.95, entropy_coeff=args.ent_coef)
            .debugging(seed=args.seed))


def train(args: argparse.Namespace) -> tuple[Any, float, int]:
    algo = make_config(args).build_algo()
    start, iterations = time.monotonic(), 0
    budget = 60.0 * args.minutes
    while (iterations < 2) if args.smoke else (time.monotonic() - start < budget):
        result = algo.train()
        iterations += 1
        runners = result.get("env_runners", {})
        print(f"iteration {iterations}: {runners.get('num_env_steps_sampled_lifetime', 0):.0f} env-steps, "
              f"{runners.get('num_episodes_lifetime', 0):.0f} episodes, return/episode (all aircraft) "
              f"{runners.get('episode_return_mean', float('nan')):.2f}, {time.monotonic() - start:.0f} s", flush=True)
    return algo, time.monotonic() - start, iterations


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true", help="a small scenario, 2 iterations, 1 episode")
    parser.add_argument("--minutes", type=float, default=20.0, help="wall-clock training budget")
    parser.add_argument("--address", default=None, help="a Ray cluster's address ('auto': the one this "
                                                          "machine belongs to); default: start a local Ray")
    parser.add_argument("--num-cpus", type=int, default=1, help="CPUs of the local Ray instance")
    parser.add_argument("--num-env-runners", type=int, default=0, help="remote env runners (0: sample locally)")
    parser.add_argument("--train-batch", type=int, default=4000, help="env-steps per update")
    parser.add_argument("--minibatch", type=int, default=1000)
    parser.add_argument("--epochs", type=int, default=5)
    parser.add_argument("--lr", type=float, default=3e-4)
    parser.add_argument("--ent-coef", type=float, default=0.0)
    parser.add_argument("--hidden", type=int, nargs="+", default=[64, 64])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("outputs/rllib/ppo"))
    parser.add_argument("--checkpoint", action="store_true", help="also save RLlib's own (pickled) checkpoint")
    parser.add_argument("--episodes", type=int, default=100, help="evaluation episodes (seeds 0..)")
    args = parser.parse_args()
    if args.smoke:
        args.train_batch, args.minibatch, args.epochs = 400, 200, 1
    torch.set_num_threads(1)

    import ray

    if args.address:
        ray.init(address=args.address)
    else:
        ray.init(num_cpus=args.num_cpus, include_dashboard=False, log_to_driver=False)
    try:
        algo, wall, iterations = train(args)
        from uas_sep_env.adapters.pettingzoo import parallel_env
        from uas_sep_env.adapters.rllib import SHARED, export_shared_actor

        pz = parallel_env(**env_config(args))
        scale = pz.env.scale.vector(pz.layout)  # the frozen divisors the training rows were divided by
        actor = export_shared_actor(algo.get_module(SHARED), args.out.with_name(args.out.name + "_actor"),
                                    activation="tanh", scale=scale,
                                    source={"algorithm": "PPO", "iterations": iterations, "wall_time_s": wall,
                                            "seed": args.seed, "settings": {k: str(v) for k, v in vars(args).items()}})
        print(f"trained {iterations} iterations in {wall:.0f} s; saved the actor {actor[0]}")
        if args.checkpoint:
            print(f"RLlib checkpoint: {algo.save_to_path(str(args.out.resolve().with_name(args.out.name + '_rllib')))}")
        algo.stop()
    finally:
        ray.shutdown()

    from uas_sep_env.baselines.row_mlp import RowMLPPolicy

    from uas_sep_env.apps.evaluation import evaluate

    result = evaluate(RowMLPPolicy.load(actor[0]), episodes=1 if args.smoke else args.episodes, seed=0,
                      progress=False, name="rllib-ppo", **({"scenario": smoke_scenario()} if args.smoke else {}))
    print(result.format_summary())
    nmac, se = result.summary()["nmac_count"]
    summary = {"policy": "rllib-ppo", "wall_time_s": wall, "iterations": iterations,
               "episodes": len(result.episodes), "nmac_per_episode": nmac, "nmac_per_episode_se": se}
    args.out.with_name(args.out.name + "_eval.json").write_text(json.dumps(summary, indent=2) + "\n")


if __name__ == "__main__":
    main()
