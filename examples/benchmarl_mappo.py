"""Train a BenchMARL MAPPO or IPPO policy on the uas-sep env, export it, evaluate it.

Runs in the BenchMARL virtual environment (``bash tools/benchmarl_venv.sh``)::

    # a few iterations on a tiny scenario (what the test runs, ~20 s)
    .venv-benchmarl/bin/python examples/benchmarl_mappo.py --smoke --out outputs/benchmarl_smoke

    # the measured MAPPO run of docs/benchmarl.md: ownship frame, 27 min wall clock, 1 thread
    OMP_NUM_THREADS=1 .venv-benchmarl/bin/python examples/benchmarl_mappo.py --algorithm mappo \\
        --frame ownship --lr 1e-3 --entropy 0.003 --critic-cells 256 256 --budget-min 27 \\
        --out outputs/benchmarl_mappo_ownship

    # the same run again from its saved config, or 10 more minutes from its final checkpoint
    .venv-benchmarl/bin/python examples/benchmarl_mappo.py --replay outputs/benchmarl_mappo_ownship/run_config.json \\
        --out outputs/replayed
    .venv-benchmarl/bin/python examples/benchmarl_mappo.py --resume outputs/benchmarl_mappo_ownship --budget-min 10

The defaults are the recipe of the shipped IPPO run (docs/benchmarl.md: IPPO, world frame,
lr 3e-4, entropy 0.001, ``[128, 128]`` actor and critic), so its documented command keeps
its meaning; ``run_config.json`` records every argument of a run whatever the defaults.

**Knobs** (full mode; BenchMARL's own yaml defaults -- 6,000-frame batches, 45 epochs,
lr 5e-5, no entropy -- are not usable on a CPU): ``--num-envs`` x ``--steps`` frames per
batch (a frame is one 1 s step of one airspace row, i.e. up to 65 aircraft decisions),
``--minibatch`` frames per gradient step, ``--epochs`` passes over each batch, ``--lr``,
``--entropy``, ``--clip``, ``--gamma``, ``--lmbda``, ``--cells`` (actor MLP),
``--critic-cells``, ``--hold-bias`` (initial actor near *hold*), ``--reward``, ``--frame``.

**MAPPO's critic.** BenchMARL's MAPPO critic is *centralised*: with no global state in the
task it reads the concatenation of every slot's row, ``N x F`` = 65 x 44 = 2,860 inputs on
the default scenario (empty slots are zero rows), and with ``share_param_critic`` (kept: 65
separate 2,860-input critics would not fit a CPU budget) one MLP gives one value per frame,
copied to every slot. That value is then a state-dependent baseline shared by all aircraft
(it learns the mean per-aircraft return over the active slots, as the masked loss averages
over them). IPPO's critic is the per-aircraft one (the slot's own row -> its value).

Full mode trains until the wall-clock budget is spent (checked after each iteration's
optimisation; BenchMARL's own evaluations count), then writes under ``--out``:

* ``run_config.json`` -- every argument of the run (``--replay`` runs it again);
* ``checkpoint.json`` -- the path of BenchMARL's final checkpoint
  (``<experiment>/checkpoints/checkpoint_<frames>.pt``: losses, optimisers, collector; not
  the on-policy buffer, refilled every iteration),
  which ``--resume <out>`` continues from (same config, a new ``--budget-min``);
* ``policy.pt`` -- the shared actor exported as a plain torch state dict
  (:class:`uas_sep_env.adapters.benchmarl.BenchMARLPolicy`, ``torch.load(..., weights_only=True)``,
  no BenchMARL needed; ``uas-sep evaluate/benchmark`` fly it by path);
* ``evaluation.json`` / ``evaluation_episodes.csv`` -- ``evaluate(policy, episodes=100,
  seed=0)`` (seeds 0-99), plus BenchMARL's CSV logs under the experiment folder.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import torch

from uas_sep_env.adapters.benchmarl import BenchMARLPolicy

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

REWARDS = {
    "training": {"nmac_entry_penalty": 30.0, "slow_flight_weight": 0.03, "fast_flight_weight": 0.015},
    "default": {},
}
"""``--reward``: the optional reward terms of the package's own PPO recipe (docs/baselines.md),
or none (the env's default ``SeparationReward()``)."""

REPLAYED = ("algorithm", "model", "embed_dim", "heads", "critic_output", "keep_best", "confirm_episodes", "smoke",
            "frame", "reward", "num_envs", "steps", "minibatch", "epochs", "lr", "entropy", "clip", "critic_loss",
            "critic_coef", "max_grad_norm", "gamma", "lmbda", "cells", "critic_cells", "hold_bias", "seed",
            "eval_every", "episodes", "degradation_R", "degradation_model", "iterations", "budget_min", "threads")
"""The arguments ``run_config.json`` records (everything that shapes the run)."""


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """The command line; ``--replay`` / ``--resume`` take the recorded arguments (explicit
    ``--budget-min`` / ``--out`` / ``--iterations`` still apply)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--algorithm", choices=("ippo", "mappo"), default="ippo")
    p.add_argument("--model", choices=("mlp", "attention"), default="mlp",
                   help="BenchMARL's MLP on the (scaled) rows, or the package's attention network "
                        "(uas_sep_env.adapters.benchmarl.AttentionModelConfig) on the rows in metres")
    p.add_argument("--embed-dim", type=int, default=64, help="attention model: embedding width")
    p.add_argument("--heads", type=int, default=4, help="attention model: attention heads")
    p.add_argument("--critic-output", choices=("frame", "aircraft"), default="frame",
                   help="MAPPO's centralised critic: one value per frame (BenchMARL's shared critic) or one per "
                        "aircraft (share_param_critic=False; the attention model's agent-specific global state)")
    p.add_argument("--keep-best", type=int, default=0,
                   help="keep the N best-screened actors of BenchMARL's evaluations and export the one that "
                        "scores best on --confirm-episodes validation episodes (0: the final actor)")
    p.add_argument("--confirm-episodes", type=int, default=100, help="validation episodes of --keep-best")
    p.add_argument("--smoke", action="store_true", help="a few iterations on a tiny scenario")
    p.add_argument("--frame", choices=("world", "ownship"), default="world", help="the task's observation_frame")
    p.add_argument("--reward", choices=tuple(REWARDS), default="training")
    p.add_argument("--num-envs", type=int, default=32, help="airspace rows collected in parallel")
    p.add_argument("--steps", type=int, default=64, help="steps per row per batch (frames = num-envs x steps)")
    p.add_argument("--minibatch", type=int, default=512, help="frames per gradient step")
    p.add_argument("--epochs", type=int, default=2, help="passes over each batch")
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--entropy", type=float, default=0.001, help="entropy coefficient")
    p.add_argument("--clip", type=float, default=0.2, help="PPO clip epsilon")
    p.add_argument("--critic-loss", choices=("l2", "smooth_l1"), default="l2",
                   help="value loss (BenchMARL's default l2; the package's PPO uses smooth_l1)")
    p.add_argument("--critic-coef", type=float, default=1.0, help="value loss weight (the package's PPO: 0.5)")
    p.add_argument("--max-grad-norm", type=float, default=5.0,
                   help="gradient clipping by norm (BenchMARL's clip_grad_val; the package's PPO: 1.0)")
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--lmbda", type=float, default=0.95)
    p.add_argument("--cells", type=int, nargs="+", default=[128, 128], help="actor MLP hidden sizes")
    p.add_argument("--critic-cells", type=int, nargs="+", default=None,
                   help="critic MLP hidden sizes (default: --cells)")
    p.add_argument("--hold-bias", type=float, default=3.0, help="initial actor logit bias towards hold (0: off)")
    p.add_argument("--budget-min", type=float, default=25.0, help="wall-clock training budget (full mode)")
    p.add_argument("--iterations", type=int, default=None, help="cap on iterations (default: smoke 3)")
    p.add_argument("--eval-every", type=int, default=100, help="BenchMARL evaluation every N iterations")
    p.add_argument("--episodes", type=int, default=100, help="final evaluation episodes (seeds 0..N-1)")
    p.add_argument("--seed", type=int, default=1000,
                   help="experiment seed; training rows fly traffic seeds seed+b, so the default keeps them apart "
                        "from the evaluation seeds 0-99")
    p.add_argument("--degradation-R", type=float, default=None, help="train under GNSS degradation")
    p.add_argument("--degradation-model", default="contamination")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=Path, default=Path("outputs/benchmarl"))
    p.add_argument("--replay", type=Path, help="run_config.json of a run: train it again")
    p.add_argument("--resume", type=Path, help="the --out folder of a run: continue from its final checkpoint")
    args = p.parse_args(argv)
    source = args.replay or (args.resume / "run_config.json" if args.resume else None)
    if source is not None:
        given = {a.lstrip("-").replace("-", "_").split("=")[0] for a in (argv or sys.argv[1:]) if a.startswith("--")}
        recorded = json.loads(Path(source).read_text())["arguments"]
        for key in (k for k in REPLAYED if k in recorded):  # runs recorded before a knob existed lack it
            if key not in given or key not in ("budget_min", "iterations"):
                setattr(args, key, recorded[key])
        if args.resume and "out" not in given:
            args.out = args.resume
    return args


def record_run(args: argparse.Namespace, command: str, restore: str | None) -> dict[str, Any]:
    """Write ``<out>/run_config.json``: the arguments of a new run, or (``--resume``) the
    recorded ones with this segment appended to ``"segments"``."""
    path = args.out / "run_config.json"
    segment = {"command": command, "resumed_from": restore, "budget_min": args.budget_min,
               "iterations": args.iterations}
    if restore is not None and path.is_file():
        run_config = json.loads(path.read_text())
        run_config["segments"].append(segment)
    else:
        run_config = {"command": command, "arguments": {k: getattr(args, k) for k in REPLAYED},
                      "segments": [segment]}
    path.write_text(json.dumps(run_config, indent=2) + "\n")
    return run_config


def build_experiment(args: argparse.Namespace, budget_s: float | None, restore_file: str | None = None) -> Any:
    """The BenchMARL experiment of the arguments (smoke or full), restored from
    ``restore_file`` if given."""
    from benchmarl.experiment import Experiment
    from benchmarl.models.mlp import MlpConfig

    from uas_sep_env.adapters.benchmarl import UASSepTask, experiment_config, ippo_config, mappo_config

    task_config: dict[str, Any] = {"observation_frame": args.frame, **REWARDS[args.reward]}
    if args.model == "attention":
        if args.frame != "world":
            raise SystemExit("--model attention reads the env's world-frame rows in metres (it rotates them "
                             "into the ownship frame itself): use --frame world")
        task_config["normalize_observation"] = False
    envs, steps, minibatch, iters = args.num_envs, args.steps, args.minibatch, args.iterations or 100_000
    eval_every, eval_episodes, cells = envs * steps * args.eval_every, 10, args.cells
    critic_cells = args.critic_cells or args.cells
    if args.smoke:
        scenario = args.out / "smoke_scenario.toml"
        scenario.write_text(SMOKE_SCENARIO)
        task_config["scenario"] = str(scenario)
        envs, steps, minibatch, iters = 4, 50, 100, args.iterations or 3
        eval_every, eval_episodes, cells, critic_cells = envs * steps * iters, 2, [32, 32], [32, 32]
    if args.degradation_R is not None:
        task_config.update(degradation_R=args.degradation_R, degradation_model=args.degradation_model)
    task = UASSepTask.DEFAULT.get_task(task_config)
    knobs: dict[str, Any] = dict(lmbda=args.lmbda, entropy_coef=args.entropy, clip_epsilon=args.clip,
                                 normalize_advantage=True, loss_critic_type=args.critic_loss,
                                 critic_coef=args.critic_coef)
    if args.algorithm == "mappo":
        knobs["share_param_critic"] = args.critic_output == "frame"
    elif args.critic_output != "frame":
        raise SystemExit("--critic-output aircraft is MAPPO's option (IPPO's critic is per aircraft already)")
    algorithm = (mappo_config if args.algorithm == "mappo" else ippo_config)(**knobs)
    if args.model == "attention":
        # two objects: BenchMARL marks the critic's config as a critic (ModelConfig.is_critic)
        model, critic = _attention_config(args, task, args.smoke), _attention_config(args, task, args.smoke)
    else:
        model, critic = MlpConfig.get_from_yaml(), MlpConfig.get_from_yaml()
        model.num_cells, critic.num_cells = list(cells), list(critic_cells)
    config = experiment_config(
        max_n_iters=iters, max_n_frames=None, on_policy_n_envs_per_worker=envs,
        on_policy_collected_frames_per_batch=envs * steps, on_policy_minibatch_size=minibatch,
        on_policy_n_minibatch_iters=args.epochs, lr=args.lr, gamma=args.gamma, clip_grad_norm=True,
        clip_grad_val=args.max_grad_norm, evaluation=True,
        evaluation_interval=eval_every, evaluation_episodes=eval_episodes, evaluation_static=True,
        save_folder=str(args.out), checkpoint_at_end=True, keep_checkpoints_num=1, create_json=True,
        exclude_buffer_from_checkpoint=True,  # on-policy: the buffer is refilled every iteration
        restore_file=restore_file)
    return Experiment(task=task, algorithm_config=algorithm, model_config=model, critic_model_config=critic,
                      seed=args.seed, config=config,
                      callbacks=_callbacks(budget_s, args.hold_bias if args.model == "mlp" else 0.0,
                                           _pool(args) if args.keep_best else None, args.model))


def _attention_config(args: argparse.Namespace, task: Any, smoke: bool) -> Any:
    """The attention model's config for the task's env layout (the actor's hold bias is set
    by the model itself, not by ``HoldBiasInit``, which edits an MLP)."""
    from uas_sep_env.adapters.benchmarl import AttentionModelConfig, UASSepTaskConfig, base_env, make_env

    layout = base_env(make_env(UASSepTaskConfig.from_dict(task.config), num_envs=1)).layout
    embed_dim, heads = (16, 2) if smoke else (args.embed_dim, args.heads)
    return AttentionModelConfig.for_layout(layout, embed_dim=embed_dim, num_heads=heads, hold_bias=args.hold_bias)


def _callbacks(budget_s: float | None, hold_bias: float, pool: Any = None, model: str = "mlp") -> list[Any]:
    from uas_sep_env.adapters.benchmarl import EpisodeMetricsCallback, HoldBiasInit, WallClockBudget

    metrics = EpisodeMetricsCallback()
    out: list[Any] = [metrics]
    if pool is not None:  # after the metrics callback: it reads the evaluation that one recorded
        out.append(_keep_best_callback(pool, metrics, model))
    if hold_bias:
        out.append(HoldBiasInit(hold_bias))
    if budget_s is not None:
        out.append(WallClockBudget(budget_s))
    return out


# ---------------------------------------------------------------------------- --keep-best selection
def _pool(args: argparse.Namespace) -> Any:
    from uas_sep_env.apps.training.selection import CandidatePool

    return CandidatePool(args.out / "candidates", args.keep_best)


def _write_actor(experiment: Any, model: str, path: Path, metadata: dict[str, Any] | None = None) -> None:
    """The experiment's actor as the file ``_read_actor`` flies (a package PPO checkpoint or a
    BenchMARL export), with ``metadata``."""
    from uas_sep_env.adapters.benchmarl import export_attention_policy, export_policy

    if model == "attention":
        export_attention_policy(experiment, path, metadata={"algorithm": experiment.algorithm_name, **(metadata or {})})
    else:
        export_policy(experiment, path, metadata=metadata)


def _scenario(args: argparse.Namespace) -> Path | None:
    """The scenario file the run flies (smoke mode's), ``None`` for the default scenario."""
    return args.out / "smoke_scenario.toml" if args.smoke else None


def _read_actor(model: str, path: Path) -> Any:
    from uas_sep_env.baselines.ppo import PPOPolicy

    return PPOPolicy.load(path) if model == "attention" else BenchMARLPolicy.load(path)


def _keep_best_callback(pool: Any, metrics: Any, model: str) -> Any:
    """A callback offering the actor of every BenchMARL evaluation to ``pool``, scored by the
    package trainer's rule (``selection_score`` of the evaluation's nominal summary: NMAC per
    episode plus the completion and delay penalties)."""
    from uas_sep_env.adapters.benchmarl import EvaluationHook
    from uas_sep_env.apps.training.selection import NOMINAL, selection_score

    def offer(experiment: Any, evaluation: dict[str, Any]) -> None:
        if evaluation["episodes"]:
            score = selection_score({NOMINAL: evaluation["summary"]}, 0.0)
            pool.offer(int(evaluation["iteration"]), score, lambda path: _write_actor(experiment, model, path))

    return EvaluationHook(metrics, offer)


def confirm_candidates(args: argparse.Namespace, experiment: Any) -> str:
    """Score the kept actors and the final one on ``--confirm-episodes`` validation episodes
    (seeds 2,000,000+: apart from the training, screen and benchmark seeds, as the package's
    trainer confirms); the file name under ``<out>/candidates`` of the lowest-scoring one
    (ties: the later). The table goes to ``<out>/selection.json``."""
    from uas_sep_env.apps.training.selection import NOMINAL, evaluate_conditions, selection_score

    final = args.out / "candidates" / "final.pt"
    _write_actor(experiment, args.model, final)
    rows = []
    for path in [*sorted((args.out / "candidates").glob("iter_*.pt")), final]:
        results = evaluate_conditions(_read_actor(args.model, path), (), args.confirm_episodes, 2_000_000,
                                      scenario=_scenario(args))
        rows.append({"file": path.name, "score": selection_score(results, 0.0),
                     "nmac_per_episode": results[NOMINAL]["nmac_count"][0]})
        print(f"confirmation of {path.name}: score {rows[-1]['score']:.3f}", flush=True)
    best = min(reversed(rows), key=lambda r: r["score"])
    (args.out / "selection.json").write_text(json.dumps({"confirm_episodes": args.confirm_episodes,
                                                          "confirm_seed": 2_000_000, "candidates": rows,
                                                          "chosen": best["file"]}, indent=2) + "\n")
    return str(best["file"])


def train(args: argparse.Namespace, experiment: Any) -> dict[str, Any]:
    """Run ``experiment`` to its budget, save its final checkpoint; the run's timings."""
    from uas_sep_env.adapters.benchmarl import BudgetReached, final_checkpoint

    start, cpu_start = time.monotonic(), time.process_time()
    stopped_by_budget = False
    try:
        experiment.run()  # BenchMARL's own end-of-run checkpoint when the iterations run out
    except BudgetReached:
        stopped_by_budget = True
    wall_s, cpu_s = time.monotonic() - start, time.process_time() - cpu_start
    checkpoint = final_checkpoint(experiment)
    (args.out / "checkpoint.json").write_text(json.dumps({"checkpoint": str(checkpoint)}, indent=2) + "\n")
    print(f"trained {experiment.n_iters_performed} iterations, {experiment.total_frames} frames in {wall_s:.0f} s"
          + (" (budget reached)" if stopped_by_budget else "") + f"; checkpoint {checkpoint}", flush=True)
    return {"wall_time_s": wall_s, "cpu_time_s": cpu_s, "stopped_by_budget": stopped_by_budget,
            "checkpoint": str(checkpoint)}


def evaluate_export(args: argparse.Namespace, experiment: Any, meta: dict[str, Any]) -> None:
    """Export the actor (the final one, or with ``--keep-best`` the confirmed best), reload
    it, score it on seeds ``0..episodes-1``, write the reports."""
    from uas_sep_env.apps.evaluation import evaluate

    metrics = next(c for c in experiment.callbacks if type(c).__name__ == "EpisodeMetricsCallback")
    meta = {"algorithm": experiment.algorithm_name, "seed": experiment.seed,
            "total_frames": int(experiment.total_frames), "iterations": int(experiment.n_iters_performed), **meta}
    if not args.keep_best:
        _write_actor(experiment, args.model, args.out / "policy.pt", meta)
    else:  # the chosen candidate, with this run's metadata
        meta["selection"] = confirm_candidates(args, experiment)
        chosen = _read_actor(args.model, args.out / "candidates" / meta["selection"])
        if args.model == "attention":
            chosen.save(args.out / "policy.pt", extra=meta)
        else:
            chosen.metadata.update(meta)
            chosen.save(args.out / "policy.pt")
    reloaded = _read_actor(args.model, args.out / "policy.pt")
    episodes = 2 if args.smoke else args.episodes
    result = evaluate(reloaded, episodes=episodes, seed=0, scenario=_scenario(args), progress=False,
                      name=f"benchmarl-{args.algorithm}")
    print(result.format_summary(), flush=True)
    report = {"policy": str(args.out / "policy.pt"), "episodes": episodes, "seeds": [0, episodes - 1],
              "summary": result.summary(), "metadata": reloaded.metadata,
              "benchmarl_evaluations": [{k: v for k, v in e.items() if k != "records"} for e in metrics.evaluations]}
    (args.out / "evaluation.json").write_text(json.dumps(report, indent=2, default=str))
    result.to_csv(args.out / "evaluation_episodes.csv")


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    restore = json.loads((args.resume / "checkpoint.json").read_text())["checkpoint"] if args.resume else None
    budget_s = None if args.smoke else args.budget_min * 60.0
    command = " ".join(["examples/benchmarl_mappo.py", *(argv if argv is not None else sys.argv[1:])])
    run_config = record_run(args, command, restore)
    experiment = build_experiment(args, budget_s, restore)
    timings = train(args, experiment)
    meta = {"budget_s": budget_s, **timings, "threads": args.threads, "command": command, "resumed_from": restore,
            "run_config": run_config["arguments"],
            "experiment_config": {k: v for k, v in experiment.config.__dict__.items()
                                  if isinstance(v, int | float | str | bool) or v is None}}
    evaluate_export(args, experiment, meta)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
