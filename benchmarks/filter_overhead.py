"""Per-step cost of the GNSS degradation and safety-filter wrappers/transforms.

Compares each Gymnasium wrapper (single env) and each TorchRL transform (batched env,
``B`` rows) with the bare env on the default 65-flight scenario. All configurations share
one base env, which is first flown ``--warmup`` steps (hold) into dense traffic; then the
configurations are stepped in interleaved rounds, so they all see the same traffic and the
same machine load. The cost is CPU time per step (``time.process_time``, robust on a shared
machine); ``--wall`` reports wall-clock time instead. Overhead = (config - bare) / bare.

For the TorchRL env the transform's own time per step (its observation-time and action-time
calls, with the same statistic over rounds) is also reported, as a share of the bare step: the
whole-step difference carries the run-to-run noise of the env step (about +-5 % here), the
own time does not (it leaves out the cache misses the stage causes the env step). Stages that
run inside the simulator's sensing pass (``uas_sep_env.sensing_threat``,
``uas_sep_env.sensing_filter``: the three degradation models directly on the env and the
paper-solver filters after them or directly on it) are charged the sensing time their steps
take over the bare env's. The 10 % target flag (B > 1) is judged on the own time, for
a stack on its outermost stage's increment (``incr. %``: the stack's own time minus that of
the stack without it).

Usage::

    python benchmarks/filter_overhead.py                 # Gym single + TorchRL B = 1, 64, 256
    python benchmarks/filter_overhead.py --batch 256 --rounds 60 --threads 2
    python benchmarks/filter_overhead.py --device cuda   # TorchRL part on a GPU (wall clock)
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch
from torchrl.envs import Compose, Transform, TransformedEnv
from uas_sep_env.wrappers import CBFActionFilter, GNSSDegradation, ObservationFilter

import uas_sep_env  # noqa: F401  (registers UASSep-v0)
import uas_sep_env.core as core
from uas_sep_env import UASSepTorchEnv
from uas_sep_env.filters import (
    CBFActionFilterTransform,
    GNSSDegradationTransform,
    ObservationFilterTransform,
)
from uas_sep_env.keys import ACTION_KEY, ACTIVE_KEY, OBSERVATION_KEY
from uas_sep_env.stages import StageTransform
from uas_sep_env.stages._in_sensing import filter_of, threat_of

GYM_CONFIGS: dict[str, Callable[[gym.Env], gym.Env]] = {
    "GNSSDegradation (adversarial)": lambda e: GNSSDegradation(e, R=0.5),
    "GNSSDegradation (contamination)": lambda e: GNSSDegradation(e, R=0.5, model="contamination"),
    "GNSSDegradation (uniform)": lambda e: GNSSDegradation(e, R=0.5, model="uniform"),
    "ObservationFilter (paper)": lambda e: ObservationFilter(e, R_max=0.5),
    "ObservationFilter (exact)": lambda e: ObservationFilter(e, R_max=0.5, solver="exact"),
    "CBFActionFilter (paper)": lambda e: CBFActionFilter(e, R_max=0.5),
    "CBFActionFilter (exact)": lambda e: CBFActionFilter(e, R_max=0.5, solver="exact"),
    "Degradation + CBF + ObservationFilter": lambda e: ObservationFilter(
        CBFActionFilter(GNSSDegradation(e, R=0.5), R_max=0.5), R_max=0.5),
}

class _Identity(Transform):
    """A do-nothing transform: the cost of ``TransformedEnv`` itself, for reference."""

    def __init__(self) -> None:
        super().__init__(in_keys=[], out_keys=[])

    def _call(self, next_tensordict):  # type: ignore[no-untyped-def]
        return next_tensordict

    def _reset(self, tensordict, tensordict_reset):  # type: ignore[no-untyped-def]
        return tensordict_reset


TORCH_CONFIGS: dict[str, Callable[[], object]] = {
    "TransformedEnv, identity (reference)": _Identity,
    "GNSSDegradation (adversarial)": lambda: GNSSDegradationTransform(R=0.5),
    "GNSSDegradation (contamination)": lambda: GNSSDegradationTransform(R=0.5, model="contamination"),
    "GNSSDegradation (uniform)": lambda: GNSSDegradationTransform(R=0.5, model="uniform"),
    "ObservationFilter (paper)": lambda: ObservationFilterTransform(R_max=0.5),
    "ObservationFilter (exact)": lambda: ObservationFilterTransform(R_max=0.5, solver="exact"),
    "CBFActionFilter (paper)": lambda: CBFActionFilterTransform(R_max=0.5),
    "CBFActionFilter (exact)": lambda: CBFActionFilterTransform(R_max=0.5, solver="exact"),
    "Degradation + ObservationFilter": lambda: Compose(
        GNSSDegradationTransform(R=0.5), ObservationFilterTransform(R_max=0.5)),
    "Degradation + CBF": lambda: Compose(GNSSDegradationTransform(R=0.5), CBFActionFilterTransform(R_max=0.5)),
    "Degradation + CBF + ObservationFilter": lambda: Compose(
        GNSSDegradationTransform(R=0.5), CBFActionFilterTransform(R_max=0.5),
        ObservationFilterTransform(R_max=0.5)),
}


def _clock(wall: bool) -> Callable[[], float]:
    return time.perf_counter if wall else time.process_time


STATISTIC: Callable[[list[float]], float] = min


def _rounds(steppers: dict[str, Callable[[], None]], rounds: int, steps: int,
            clock: Callable[[], float]) -> dict[str, float]:
    """A statistic (``--stat``: the minimum by default, the least disturbed by other jobs on a
    shared machine; or the median) over rounds of the mean time per step (s) of each
    stepper; the order rotates."""
    names = list(steppers)
    samples: dict[str, list[float]] = {name: [] for name in names}
    for r in range(rounds):
        for name in names[r % len(names):] + names[: r % len(names)]:
            start = clock()
            for _ in range(steps):
                steppers[name]()
            samples[name].append((clock() - start) / steps)
    return {name: STATISTIC(v) for name, v in samples.items()}


def bench_gym(warmup: int, rounds: int, steps: int, clock: Callable[[], float]) -> dict[str, float]:
    base = gym.make("UASSep-v0")
    n = base.unwrapped.n_flights
    hold = np.ones(n, dtype=np.int64)
    envs = {"bare env": base, **{name: make(base) for name, make in GYM_CONFIGS.items()}}
    for env in envs.values():
        env.reset(seed=0)  # seeds each wrapper; all share (and reset) the one base env
    for _ in range(warmup):
        base.step(hold)

    def stepper(env: gym.Env) -> Callable[[], None]:
        return lambda: env.step(hold)

    return _rounds({name: stepper(env) for name, env in envs.items()}, rounds, steps, clock)


def bench_torch(batch: int, device: str, warmup: int, rounds: int, steps: int,
                clock: Callable[[], float]) -> tuple[dict[str, float], float, float]:
    base = UASSepTorchEnv(num_envs=batch, device=device, seed=0, validate_actions=False)
    n = base.n_flights
    hold = torch.ones(batch, n, dtype=torch.long, device=device)
    envs = {"bare env": base,
            **{name: TransformedEnv(base, make()) for name, make in TORCH_CONFIGS.items()}}
    tds = {name: env.reset() for name, env in envs.items()}
    td = tds["bare env"]
    for _ in range(warmup):
        td[ACTION_KEY] = hold
        td = base.step(td)["next"]
    obs = td[OBSERVATION_KEY]
    layout = base.layout
    valid = obs[..., [layout.intruder_column(k, "valid") for k in range(layout.num_intruders)]]
    flying = float(td[ACTIVE_KEY].float().sum(1).mean())
    pairs = float(valid.sum((1, 2)).mean())
    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)

    sensing = _time_sensing(clock)
    sensed: dict[str, list[list[float]]] = {name: [] for name in envs}

    def stepper(name: str) -> Callable[[], None]:
        env = envs[name]

        def step() -> None:
            current = tds[name]
            current[ACTION_KEY] = hold
            before = sensing[0]
            tds[name] = env.step(current)["next"]
            sync()
            sensed[name].append([sensing[0] - before, 0.0])

        return step

    own = {name: _time_transform(env.transform, clock) for name, env in envs.items() if name != "bare env"}
    times = _rounds({name: stepper(name) for name in envs}, rounds, steps, clock)
    sensing_time = {name: _own_per_step(spent, rounds, steps) for name, spent in sensed.items()}
    # Stages run inside the sensing pass (uas_sep_env.sensing_threat, .sensing_filter) are charged the sensing
    # time its steps take over the bare env's (the same statistic over the same rounds).
    charged = {name: sensing_time[name] - sensing_time["bare env"] if _in_sensing(envs[name]) else 0.0
               for name in own}
    return times, {name: _own_per_step(spent, rounds, steps) + charged[name]
                   for name, spent in own.items()}, flying, pairs


def _in_sensing(env: TransformedEnv) -> bool:
    """Whether the env's first transform runs inside the sensing pass (a threat, or a safety
    filter with a sensing form; the stages that follow it may join it)."""
    transforms = list(env.transform) if isinstance(env.transform, Compose) else [env.transform]
    first = transforms[0] if transforms else None
    airspace = env.base_env.airspace
    return isinstance(first, StageTransform) and (threat_of(first.stage, airspace) is not None
                                                  or filter_of(first.stage, airspace) is not None)


def _time_sensing(clock: Callable[[], float]) -> list[float]:
    """Accumulate the time the simulator's fused sensing pass takes, with the preparation of a
    sensing plan (``[seconds]``, growing): where stages run inside the sensing pass, that is
    where their cost is."""
    total = [0.0]

    def timed(inner: Callable[..., object]) -> Callable[..., object]:
        def call(*args, **kwargs):  # type: ignore[no-untyped-def]
            start = clock()
            try:
                return inner(*args, **kwargs)
            finally:
                total[0] += clock() - start

        return call

    core.sense_arrays = timed(core.sense_arrays)
    core.BatchedAirspace._sensing_plan = timed(core.BatchedAirspace._sensing_plan)
    return total


def _time_transform(transform: Transform, clock: Callable[[], float]) -> list[list[float]]:
    """Record the time ``transform`` spends in its own step and inverse (action) calls, one
    ``[step, inverse]`` entry per env step: the stage's own cost, free of the run-to-run
    noise of the env step around it (it leaves out the caches the stage evicts)."""
    spent: list[list[float]] = []
    for slot, method in enumerate(("inv", "_step")):  # an env step calls inv, then _step
        inner = getattr(transform, method)

        def timed(*args, _inner=inner, _slot=slot, **kwargs):  # type: ignore[no-untyped-def]
            start = clock()
            try:
                return _inner(*args, **kwargs)
            finally:
                if _slot == 0 or not spent:
                    spent.append([0.0, 0.0])
                spent[-1][_slot] += clock() - start

        setattr(transform, method, timed)
    return spent


def _own_per_step(spent: list[list[float]], rounds: int, steps: int) -> float:
    """The statistic over rounds (as for the whole steps) of the mean own time per step."""
    per_step = [sum(entry) for entry in spent[-rounds * steps:]]
    return STATISTIC([sum(per_step[r * steps:(r + 1) * steps]) / steps for r in range(rounds)])


INNER: dict[str, str] = {
    "Degradation + ObservationFilter": "GNSSDegradation (adversarial)",
    "Degradation + CBF": "GNSSDegradation (adversarial)",
    "Degradation + CBF + ObservationFilter": "Degradation + CBF",
}
"""Each stacked configuration and the one without its outermost stage: the outermost stage's
increment (own time of the stack minus own time of the rest) is what its target flag judges,
as the target reads "each filter's increment over degradation"."""


def report(title: str, times: dict[str, float], target: float | None,
           own: dict[str, float] | None = None) -> None:
    """Print ms/step and the overhead over the bare step; with ``own``, also each
    transform's own time per step (and its share of the bare step), the less noisy figure,
    and for stacks the outermost stage's increment."""
    bare = times["bare env"]
    print(f"\n{title}")
    header = f"{'configuration':40s} {'ms/step':>9s} {'overhead':>9s}"
    if own is not None:
        header += f" {'own ms':>8s} {'own %':>7s} {'incr. %':>8s}"
    print(header)
    for name, t in times.items():
        extra = "" if name == "bare env" else f"{100.0 * (t - bare) / bare:8.1f}%"
        line = f"{name:40s} {1e3 * t:9.3f} {extra:>9s}"
        measured = t - bare
        if own is not None and name in own:
            measured = own[name]
            line += f" {1e3 * own[name]:8.3f} {100.0 * own[name] / bare:6.1f}%"
            if INNER.get(name) in own:
                measured = own[name] - own[INNER[name]]
                line += f" {100.0 * measured / bare:7.1f}%"
            else:
                line += " " * 9
        if target is not None and name != "bare env":
            line += "  ok" if measured <= target * bare else "  > target"
        print(line)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, nargs="*", default=[1, 64, 256],
                        help="TorchRL batch sizes B (default 1 64 256)")
    parser.add_argument("--device", default="cpu", help="torch device of the TorchRL env")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--warmup", type=int, default=400, help="steps into dense traffic")
    parser.add_argument("--rounds", type=int, default=30, help="interleaved timing rounds")
    parser.add_argument("--steps", type=int, default=2, help="steps per config per round")
    parser.add_argument("--wall", action="store_true", help="wall clock instead of CPU time")
    parser.add_argument("--skip-gym", action="store_true", help="TorchRL part only")
    parser.add_argument("--stat", choices=("min", "median"), default="min",
                        help="statistic over rounds (default min: robust to other jobs)")
    args = parser.parse_args()
    global STATISTIC
    STATISTIC = min if args.stat == "min" else statistics.median
    torch.set_num_threads(args.threads)
    wall = args.wall or args.device.startswith("cuda")
    clock = _clock(wall)
    unit = "wall-clock" if wall else "CPU"
    print(f"torch {torch.__version__}, {args.threads} thread(s), {unit} time ({args.stat} over rounds), "
          f"default scenario (65 flights), warmup {args.warmup} steps, {args.rounds} rounds x "
          f"{args.steps} steps")
    if not args.skip_gym:
        report("Gymnasium, single env (UASSep-v0)",
               bench_gym(args.warmup, args.rounds, args.steps, clock), None)
    for batch in args.batch:
        with torch.inference_mode():  # as evaluation and sweeps step the env
            times, own, flying, pairs = bench_torch(batch, args.device, args.warmup, args.rounds,
                                                    args.steps, clock)
        report(f"TorchRL, B = {batch} on {args.device} ({flying:.0f} aircraft flying, {pairs:.0f} "
               "intruders in view per row)", times, 0.10 if batch > 1 else None, own)


if __name__ == "__main__":
    main()
