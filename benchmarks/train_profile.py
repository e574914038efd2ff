"""Where a PPO training iteration spends its time, per phase, for one or more configs.

Builds the trainer's own parts (:func:`uas_sep_env.apps.training.ppo.make_env`, the learner of
:mod:`uas_sep_env.apps.training.learner`) for each config, runs ``--warmup`` iterations so the
airspaces fill with traffic, then times ``--iterations`` more, phase by phase: rollout
collection, GAE (:func:`advantages`), flattening and the PPO epochs (:func:`optimise`). The
configs are interleaved round by round (the machine is shared: each round runs every config
once) and the per-phase figures are medians over the rounds, in process CPU time (what the
load disturbs least) and wall time. ``--profile`` also prints torch.profiler's top operators
of one PPO update. Nothing here is asserted.

    python benchmarks/train_profile.py [--configs default recipe:fast15] [--warmup 30]
                                       [--iterations 5] [--rounds 3] [--profile]

A config is ``default`` (``TrainConfig()``), ``recipe:<name>`` (a shipped recipe, see
``uas_sep_env.apps.training.recipe``) or a path to a JSON file of ``TrainConfig`` fields.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import Any

import torch

PHASES = ("collect", "gae", "flatten", "epochs")


@dataclass
class _Bench:
    name: str
    config: Any
    models: Any
    batches: Iterator[Any]
    collector: Any


def _config(spec: str) -> Any:
    from uas_sep_env.apps.training import TrainConfig
    from uas_sep_env.apps.training.recipe import load_recipe

    if spec == "default":
        return TrainConfig()
    if spec.startswith("recipe:"):
        return load_recipe(spec.removeprefix("recipe:"))
    import json
    from pathlib import Path

    return TrainConfig.from_dict(json.loads(Path(spec).read_text()))


def _build(spec: str, warmup: int) -> _Bench:
    from torchrl.collectors import Collector

    from uas_sep_env.apps.training.learner import make_models, update
    from uas_sep_env.apps.training.ppo import _initial_networks, make_env
    from uas_sep_env.apps.training.shaping import MixedScenarios
    from uas_sep_env.scenario_generator import RandomScenarios

    config = replace(_config(spec), progress=False)
    torch.manual_seed(config.seed)
    scenario = MixedScenarios(RandomScenarios(), fixed_fraction=config.fixed_scenario_fraction)
    env, _ = make_env(config, scenario)
    actor, critic = _initial_networks(config, env.base_env.layout)
    models = make_models(config, actor, critic)
    collector = Collector(env, models.actor, frames_per_batch=config.num_envs * config.rollout_steps,
                          total_frames=-1, auto_register_policy_transforms=False)
    batches = iter(collector)
    for _ in range(warmup):
        update(config, models, next(batches))
    return _Bench(spec, config, models, batches, collector)


def _timed(fn: Any) -> tuple[Any, float, float]:
    cpu, wall = time.process_time(), time.perf_counter()
    out = fn()
    return out, time.process_time() - cpu, time.perf_counter() - wall


def _iteration(bench: _Bench) -> dict[str, tuple[float, float]]:
    from uas_sep_env.apps.training.learner import advantages, flatten_active, optimise

    data, *collect = _timed(lambda: next(bench.batches))
    _, *gae = _timed(lambda: advantages(bench.models, data))
    (samples, _), *flat = _timed(lambda: flatten_active(bench.models, data))
    _, *epochs = _timed(lambda: optimise(bench.config, bench.models, samples))
    times = dict(zip(PHASES, (collect, gae, flat, epochs), strict=True))
    return {k: (v[0], v[1]) for k, v in times.items()} | {"samples": (float(samples.batch_size[0]), 0.0)}


def _profile(bench: _Bench) -> None:
    from torch.profiler import ProfilerActivity, profile

    from uas_sep_env.apps.training.learner import advantages, flatten_active, optimise

    data = next(bench.batches)
    advantages(bench.models, data)
    samples, _ = flatten_active(bench.models, data)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        optimise(bench.config, bench.models, samples)
    print(f"\n{bench.name}: top operators of one PPO update ({samples.batch_size[0]} samples)")
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=12))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--configs", nargs="+", default=["default", "recipe:fast15"])
    parser.add_argument("--warmup", type=int, default=30, help="iterations before timing (traffic fills up)")
    parser.add_argument("--iterations", type=int, default=5, help="timed iterations per config and round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--profile", action="store_true", help="print torch.profiler's top operators")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    benches = [_build(spec, args.warmup) for spec in args.configs]
    per_round: dict[str, list[dict[str, tuple[float, float]]]] = {b.name: [] for b in benches}
    for _ in range(args.rounds):
        for bench in benches:
            runs = [_iteration(bench) for _ in range(args.iterations)]
            per_round[bench.name].append({k: (sum(r[k][0] for r in runs) / len(runs),
                                              sum(r[k][1] for r in runs) / len(runs)) for k in runs[0]})
    print(f"per iteration, medians over {args.rounds} rounds of {args.iterations} iterations "
          f"(after {args.warmup} warm-up iterations), {args.threads} thread(s)")
    print(f"{'config':<28}{'samples':>9}" + "".join(f"{p + ' cpu s':>14}" for p in PHASES)
          + f"{'total cpu s':>13}{'total wall s':>14}")
    for bench in benches:
        rounds = per_round[bench.name]
        med = {k: (statistics.median(r[k][0] for r in rounds), statistics.median(r[k][1] for r in rounds))
               for k in rounds[0]}
        cpu = sum(med[p][0] for p in PHASES)
        wall = sum(med[p][1] for p in PHASES)
        shares = "".join(f"{med[p][0]:>8.3f} {100 * med[p][0] / cpu:>3.0f}%" for p in PHASES)
        print(f"{bench.name:<28}{med['samples'][0]:>9.0f}{shares}{cpu:>13.3f}{wall:>14.3f}")
    if args.profile:
        for bench in benches:
            _profile(bench)
    for bench in benches:
        bench.collector.shutdown()


if __name__ == "__main__":
    main()
