"""Sustained per-step overhead of each per-aircraft GNSS threat model over the bare step.

Each threat model is given to the simulator (``UASSepTorchEnv(stages=[threat])``, so it runs
in the sensing pass where it has a kernel form) and flown beside the bare env from the same
seed with the same actions: every env is flown ``--warmup`` steps into dense traffic, then
the envs are stepped in alternation, ``--steps`` sustained steps each per round (the order
rotates every round), so each threat's round can be paired with the bare env's round. With
``--post-hoc`` each model also runs after the step, in torch (behind a pass-through
transform, so its ``StageTransform`` does not hand it to the simulator). It prints, per
configuration, the median step time and the median over rounds of the paired difference,
absolute and as a share of the bare step (issue 27's target: each per-aircraft threat model
<= +25 % at B = 256, one thread).

Usage::

    python benchmarks/threat_overhead.py                  # B = 256, one thread
    python benchmarks/threat_overhead.py --rounds 10 --steps 20
    python benchmarks/threat_overhead.py --models gauss_markov,dropout --post-hoc
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import Any

import torch
from stack_step_cost import paired_rounds, print_paired
from torchrl.envs import Compose, Transform, TransformedEnv

from uas_sep_env import UASSepTorchEnv
from uas_sep_env.stages import ObservationStage, make_threat
from uas_sep_env.stages.torchrl import StageTransform

MODELS: dict[str, Callable[[], ObservationStage]] = {
    "gauss_markov": lambda: make_threat("gauss_markov", R=0.5),
    "gauss_markov (velocity)": lambda: make_threat("gauss_markov", R=0.5, sigma_speed_mps=1.0),
    "dropout": lambda: make_threat("dropout", R=0.5, rate_per_s=0.05),
    "spoofing": lambda: make_threat("spoofing", R=0.5, fraction=0.5),
    "heading": lambda: make_threat("heading", R=0.5),
    "heading (hide_danger)": lambda: make_threat("heading", R=0.5, mode="hide_danger"),
}


class PassThrough(Transform):
    """A transform that is not a stage transform and changes nothing: the stage transforms
    behind it run after the step, on the rows it passes on."""

    def _call(self, next_tensordict: Any) -> Any:
        return next_tensordict

    def _reset(self, tensordict: Any, tensordict_reset: Any) -> Any:
        return tensordict_reset


def measure(batch: int, warmup: int, rounds: int, steps: int, models: tuple[str, ...],
            post_hoc: bool = False) -> dict[str, list[float]]:
    """Per-round mean step times (ms) of the bare env and of each threat model in ``models``
    given to the simulator (with ``post_hoc``, also the same model run after the step: the
    env's step followed by the stage in torch)."""
    envs: dict[str, Any] = {"bare env": UASSepTorchEnv(num_envs=batch, seed=0, validate_actions=False)}
    for name in models:
        envs[name] = UASSepTorchEnv(num_envs=batch, seed=0, validate_actions=False, stages=[MODELS[name]()])
        if post_hoc:
            base = UASSepTorchEnv(num_envs=batch, seed=0, validate_actions=False)
            envs[f"{name} [post hoc]"] = TransformedEnv(base, Compose(PassThrough(), StageTransform(MODELS[name]())))
    return paired_rounds(envs, batch, warmup, rounds, steps)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--warmup", type=int, default=300, help="steps into dense traffic")
    parser.add_argument("--rounds", type=int, default=15)
    parser.add_argument("--steps", type=int, default=20, help="sustained steps per env per round")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--models", default=",".join(MODELS), help=f"comma-separated, of: {', '.join(MODELS)}")
    parser.add_argument("--post-hoc", action="store_true", help="also time each model run after the step")
    args = parser.parse_args()
    models = tuple(name.strip() for name in args.models.split(",") if name.strip())
    unknown = [name for name in models if name not in MODELS]
    if unknown:
        parser.error(f"unknown --models {unknown}; choose from {list(MODELS)}")
    torch.set_num_threads(args.threads)
    samples = measure(args.batch, args.warmup, args.rounds, args.steps, models, args.post_hoc)
    print(f"torch {torch.__version__}, {args.threads} thread(s), B = {args.batch}, {args.rounds} rounds x "
          f"{args.steps} sustained steps after {args.warmup} warm-up steps")
    print_paired(samples, width=36)


if __name__ == "__main__":
    main()
