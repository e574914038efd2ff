"""Train a BenchMARL MAPPO or IPPO policy on the uas-sep env, export it, evaluate it.

Runs in the BenchMARL virtual environment (``bash tools/benchmarl_venv.sh``)::

    # a few iterations on a tiny scenario (what the test runs, ~20 s)
    .venv-benchmarl/bin/python examples/benchmarl_mappo.py --smoke

    # the measured run of docs/benchmarl.md: IPPO, 45 min wall clock, 1 thread, the default
    # scenario (65 flights/episode), then 100 seeded episodes (seeds 0-99)
    .venv-benchmarl/bin/python examples/benchmarl_mappo.py --algorithm ippo --budget-min 45 \\
        --out outputs/benchmarl_ippo

Full mode trains until the wall-clock budget is spent (checked after each iteration's
optimisation; BenchMARL's own evaluations count), exports the shared actor as a plain torch
state dict (``<out>/policy.pt``, loadable with ``torch.load(..., weights_only=True)`` by
:class:`uas_sep_env.benchmarl.BenchMARLPolicy`, no BenchMARL needed) and scores it with
``uas_sep_env.evaluation.evaluate(policy, episodes=100, seed=0)`` (``<out>/evaluation.json``).
BenchMARL's CSV logs (``eval_episode_nmac_count_mean.csv`` and friends) are under ``<out>``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import torch

from uas_sep_env.benchmarl import BenchMARLPolicy

SMOKE_SCENARIO = """\
# Smoke-test airspace: one crossing of two 1.2 km routes, three flights each (~100 s episodes).
name = "smoke-crossing"
spawn_window_s = 40
min_spawn_spacing_m = 150
time_limit_s = 300

[[routes]]
name = "we"
waypoints = [[-600, 0], [600, 0]]
flights = 3

[[routes]]
name = "sn"
waypoints = [[0, -600], [0, 600]]
flights = 3
"""

TRAINING_REWARD = {"nmac_entry_penalty": 30.0, "slow_flight_weight": 0.03, "fast_flight_weight": 0.015}
"""The optional reward terms the package's own PPO recipe trains with (docs/baselines.md)."""


def _callbacks(budget_s: float | None, hold_bias: float) -> list[Any]:
    from uas_sep_env.benchmarl import EpisodeMetricsCallback, HoldBiasInit, WallClockBudget

    out: list[Any] = [EpisodeMetricsCallback()]
    if hold_bias:
        out.append(HoldBiasInit(hold_bias))
    if budget_s is not None:
        out.append(WallClockBudget(budget_s))
    return out


def build_experiment(args: argparse.Namespace, out: Path, budget_s: float | None) -> Any:
    """The BenchMARL experiment of the command line (smoke or full)."""
    from benchmarl.experiment import Experiment
    from benchmarl.models.mlp import MlpConfig

    from uas_sep_env.benchmarl import UASSepTask, experiment_config, ippo_config, mappo_config

    if args.smoke:
        scenario = out / "smoke_scenario.toml"
        scenario.write_text(SMOKE_SCENARIO)
        task_config: dict[str, Any] = {"scenario": str(scenario)}
        envs, steps, minibatch, epochs, iters = 4, 50, 100, 2, args.iterations or 3
        eval_every, eval_episodes, cells = envs * steps * iters, 2, [32, 32]
    else:
        task_config = {}
        envs, steps, minibatch, epochs, iters = 32, 64, 512, 2, args.iterations or 100_000
        eval_every, eval_episodes, cells = envs * steps * args.eval_every, 10, [128, 128]
    task_config.update(TRAINING_REWARD)
    if args.degradation_R is not None:
        task_config.update(degradation_R=args.degradation_R, degradation_model=args.degradation_model)
    task = UASSepTask.DEFAULT.get_task(task_config)
    algorithm = (mappo_config if args.algorithm == "mappo" else ippo_config)(
        lmbda=0.95, entropy_coef=0.001, clip_epsilon=0.2, normalize_advantage=True)
    model = MlpConfig.get_from_yaml()
    model.num_cells = cells
    config = experiment_config(
        max_n_iters=iters, max_n_frames=None, on_policy_n_envs_per_worker=envs,
        on_policy_collected_frames_per_batch=envs * steps, on_policy_minibatch_size=minibatch,
        on_policy_n_minibatch_iters=epochs, lr=args.lr, gamma=0.99, evaluation=True,
        evaluation_interval=eval_every, evaluation_episodes=eval_episodes, evaluation_static=True,
        save_folder=str(out), checkpoint_at_end=False, create_json=True)
    return Experiment(task=task, algorithm_config=algorithm, model_config=model, seed=args.seed, config=config,
                      callbacks=_callbacks(budget_s, args.hold_bias))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--algorithm", choices=("ippo", "mappo"), default="ippo")
    parser.add_argument("--smoke", action="store_true", help="a few iterations on a tiny scenario")
    parser.add_argument("--budget-min", type=float, default=45.0, help="wall-clock training budget (full mode)")
    parser.add_argument("--iterations", type=int, default=None, help="cap on iterations (default: smoke 3)")
    parser.add_argument("--eval-every", type=int, default=100, help="BenchMARL evaluation every N iterations")
    parser.add_argument("--episodes", type=int, default=100, help="final evaluation episodes (seeds 0..N-1)")
    parser.add_argument("--seed", type=int, default=1000,
                        help="experiment seed; training rows fly traffic seeds seed+b, so the default keeps "
                             "them apart from the evaluation seeds 0-99")
    parser.add_argument("--lr", type=float, default=3e-4)
    parser.add_argument("--hold-bias", type=float, default=3.0)
    parser.add_argument("--degradation-R", type=float, default=None, help="train under GNSS degradation")
    parser.add_argument("--degradation-model", default="contamination")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("outputs/benchmarl"))
    args = parser.parse_args(argv)

    from uas_sep_env.benchmarl import BudgetReached, export_policy
    from uas_sep_env.evaluation import evaluate

    torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    budget_s = None if args.smoke else args.budget_min * 60.0
    experiment = build_experiment(args, args.out, budget_s)
    metrics = next(c for c in experiment.callbacks if type(c).__name__ == "EpisodeMetricsCallback")
    start, cpu_start = time.monotonic(), time.process_time()
    stopped_by_budget = False
    try:
        experiment.run()
    except BudgetReached:
        stopped_by_budget = True
    wall_s, cpu_s = time.monotonic() - start, time.process_time() - cpu_start
    print(f"trained {experiment.n_iters_performed} iterations, {experiment.total_frames} frames in {wall_s:.0f} s"
          + (" (budget reached)" if stopped_by_budget else ""), flush=True)

    meta = {"budget_s": budget_s, "wall_time_s": wall_s, "cpu_time_s": cpu_s, "stopped_by_budget": stopped_by_budget,
            "threads": args.threads, "command": " ".join(["examples/benchmarl_mappo.py", *(argv or sys.argv[1:])]),
            "experiment_config": {k: v for k, v in experiment.config.__dict__.items()
                                  if isinstance(v, int | float | str | bool) or v is None},
            "hold_bias": args.hold_bias}
    policy = export_policy(experiment, args.out / "policy.pt", metadata=meta)
    reloaded = BenchMARLPolicy.load(args.out / "policy.pt")
    scenario = None if not args.smoke else args.out / "smoke_scenario.toml"
    episodes = 2 if args.smoke else args.episodes
    result = evaluate(reloaded, episodes=episodes, seed=0, scenario=scenario, progress=False,
                      name=f"benchmarl-{args.algorithm}")
    print(result.format_summary(), flush=True)
    report = {"policy": str(args.out / "policy.pt"), "episodes": episodes, "seeds": [0, episodes - 1],
              "summary": result.summary(), "metadata": policy.metadata,
              "benchmarl_evaluations": [{k: v for k, v in e.items() if k != "records"} for e in metrics.evaluations]}
    (args.out / "evaluation.json").write_text(json.dumps(report, indent=2, default=str))
    result.to_csv(args.out / "evaluation_episodes.csv")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
