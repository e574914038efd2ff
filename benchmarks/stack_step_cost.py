"""Whole-step cost of stage stacks on the batched TorchRL env, paired with the bare step.

What a user pays per ``env.step`` for each stage stack: the bare env and each stack
(degradation; + observation filter; + CBF filter; + CBF filter + observation filter;
+ predictive filter; + certified filter; each per-aircraft threat model), each on a base env
of its own, seeded alike and flown ``--warmup`` steps into dense traffic (the transforms hand
their stages to that env's simulator at the first reset), are stepped in alternation (the
order rotates every round), so each stack's sustained step time can be paired with the bare
step time of the same round. It prints the minimum and median step time and the median of
the paired differences, the figure least moved by a machine whose load drifts during the run.

An action filter changes the traffic it flies: under the CBF filter the aircraft slow down
for each other and bunch up (~50 % more in-range pairs than the bare env under the same hold
commands at B = 256), and the bare step itself costs more in that traffic. So each stack
with an action filter is also paired with a **same-traffic twin**: a bare env of the same
seed stepped, right after the stack in every round, with the commands the stack's filter
applied (recorded at the simulator), so both fly the same states step for step. The stack's
difference to its twin is what its stages cost; its difference to the bare env adds what its
traffic costs (``--no-twins`` leaves the twins out).

Usage::

    python benchmarks/stack_step_cost.py                    # B = 256, one thread
    python benchmarks/stack_step_cost.py --batch 64 --rounds 80
    python benchmarks/stack_step_cost.py --stacks "degradation,degradation + predictive"
    python benchmarks/stack_step_cost.py --given      # and each stack given to the simulator
    python benchmarks/stack_step_cost.py --no-twins   # pair every stack with the bare env only
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from typing import Any

import torch
from torchrl.envs import Compose, Transform, TransformedEnv

from uas_sep_env import UASSepTorchEnv
from uas_sep_env.filters import (
    CBFActionFilterTransform,
    GNSSDegradationTransform,
    ObservationFilterTransform,
    PredictiveFilterTransform,
)
from uas_sep_env.keys import ACTION_KEY
from uas_sep_env.stages import ActionStage, make_filter, make_threat
from uas_sep_env.stages.torchrl import StageTransform

STACKS: dict[str, Callable[[], Transform]] = {
    "degradation": lambda: GNSSDegradationTransform(R=0.5),
    "degradation + observation filter": lambda: Compose(
        GNSSDegradationTransform(R=0.5), ObservationFilterTransform(R_max=0.5)),
    "degradation + CBF": lambda: Compose(GNSSDegradationTransform(R=0.5), CBFActionFilterTransform(R_max=0.5)),
    "degradation + CBF + observation filter": lambda: Compose(
        GNSSDegradationTransform(R=0.5), CBFActionFilterTransform(R_max=0.5), ObservationFilterTransform(R_max=0.5)),
    "degradation + predictive": lambda: Compose(GNSSDegradationTransform(R=0.5), PredictiveFilterTransform(R_max=0.5)),
    "degradation + certified": lambda: Compose(GNSSDegradationTransform(R=0.5),
                                               StageTransform(make_filter("certified", 1.0))),
    "degradation + certified (predictive fallback)": lambda: Compose(
        GNSSDegradationTransform(R=0.5), StageTransform(make_filter("certified", 1.0, fallback="predictive"))),
    "gauss_markov": lambda: StageTransform(make_threat("gauss_markov", R=0.5)),
    "dropout": lambda: StageTransform(make_threat("dropout", R=0.5)),
    "heading": lambda: StageTransform(make_threat("heading", R=0.5)),
    "spoofing": lambda: StageTransform(make_threat("spoofing", R=0.5)),
}



def _stages_of(transform: Transform) -> list:
    """The stages of a stack's transforms, innermost first."""
    return [t.stage for t in (transform.transforms if isinstance(transform, Compose) else [transform])]


class RecordingEnv(UASSepTorchEnv):
    """The batched env, keeping (while ``recording``) the commands its simulator applied at
    each step (what an action filter in front of it, or given to it, applied), for a
    same-traffic twin to replay. A stack and its twin both record, so the recording's small
    cost is paid alike; the other envs do not."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.recording = False
        self.applied: list[torch.Tensor] = []
        self._key_of: tuple[Any, Any, int, tuple[str, ...] | None] | None = None  # (plan, stages, deciding, key)

    def _applied_key(self) -> tuple[str, ...] | None:
        """The report of the outermost action stage the simulator decides (given to it, or
        handed by transforms), whose codes are what it applies; ``None``: it applies the
        codes it receives. Found again only when the plan or its stages change."""
        plan = self.airspace.stages
        if plan is None:
            return None
        known = self._key_of
        if known is None or known[0] is not plan or known[1] is not plan.stages or known[2] != plan.deciding:
            decided = [s.report_key for s in plan.stages[:plan.deciding] if isinstance(s, ActionStage)]
            key = ("agents", "info", decided[-1], "filtered_action") if decided else None
            self._key_of = (plan, plan.stages, plan.deciding, key)
        return self._key_of[3]

    def _step(self, tensordict: Any) -> Any:
        if not self.recording:
            return super()._step(tensordict)
        key = self._applied_key()
        if key is None:
            self.applied.append(tensordict.get(ACTION_KEY).clone())
            return super()._step(tensordict)
        out = super()._step(tensordict)
        self.applied.append(out.get(key).clone())
        return out


def _has_action_stage(transform: Transform) -> bool:
    return any(isinstance(stage, ActionStage) for stage in _stages_of(transform))


def measure(batch: int, warmup: int, rounds: int, steps: int,
            stacks: tuple[str, ...] = tuple(STACKS), given: bool = False,
            twins: bool = True) -> tuple[dict[str, list[float]], dict[str, str]]:
    """Per-round mean step times (ms) of the bare env and each stack named in ``stacks``
    (with ``given``, also each stack given to the simulator, ``UASSepTorchEnv(stages=...)``,
    flown into the same traffic by the same seed and actions; with ``twins``, each stack with
    an action filter's same-traffic twin), and each such stack's twin by stack name."""
    def base() -> RecordingEnv:
        return RecordingEnv(num_envs=batch, seed=0, validate_actions=False)

    envs: dict[str, Any] = {"bare env": base()}
    twin_of: dict[str, str] = {}
    for name in stacks:
        transform = STACKS[name]()
        envs[name] = TransformedEnv(base(), transform)
        if twins and _has_action_stage(transform):
            twin_of[name] = f"{name} · same-traffic twin"
            envs[twin_of[name]] = base()
    for name in (stacks if given else ()):
        transform = STACKS[name]()
        envs[f"{name} [stages=]"] = RecordingEnv(num_envs=batch, seed=0, validate_actions=False,
                                                 stages=_stages_of(transform))
        if twins and _has_action_stage(transform):
            twin_of[f"{name} [stages=]"] = f"{name} [stages=] · same-traffic twin"
            envs[twin_of[f"{name} [stages=]"]] = base()
    return paired_rounds(envs, batch, warmup, rounds, steps, twin_of), twin_of


def _base_of(env: Any) -> Any:
    return env.base_env if isinstance(env, TransformedEnv) else env


def paired_rounds(envs: dict[str, Any], batch: int, warmup: int, rounds: int, steps: int,
                  twin_of: dict[str, str] | None = None) -> dict[str, list[float]]:
    """Fly every env (the first the bare one) ``warmup`` hold steps into dense traffic, then
    step them in alternation, ``steps`` sustained steps each per round, the order rotating
    every round; per-round mean step times (ms) by name. ``twin_of`` maps an env to its
    twin: the twin is stepped right after it, with the commands its simulator received (a
    :class:`RecordingEnv` underneath each)."""
    twin_of = twin_of or {}
    for name in (*twin_of, *twin_of.values()):
        _base_of(envs[name]).recording = True
    tds = {name: env.reset() for name, env in envs.items()}
    hold = torch.ones(batch, next(iter(envs.values())).n_flights, dtype=torch.long)
    twins = set(twin_of.values())
    leaders = [name for name in envs if name not in twins]
    samples: dict[str, list[float]] = {name: [] for name in envs}

    def fly(name: str, count: int, replayed: list[torch.Tensor] | None = None) -> float:
        env, td = envs[name], tds[name]
        start = time.perf_counter()
        for s in range(count):
            td[ACTION_KEY] = hold if replayed is None else replayed[s]
            td = env.step(td)["next"]
        tds[name] = td
        return 1e3 * (time.perf_counter() - start) / count

    def fly_with_twin(name: str, count: int) -> tuple[float, float | None]:
        twin = twin_of.get(name)
        if twin is None:
            return fly(name, count), None
        base, twin_base = _base_of(envs[name]), _base_of(envs[twin])
        base.applied.clear()
        own = fly(name, count)
        replayed = list(base.applied)
        twin_base.applied.clear()
        return own, fly(twin, count, replayed)

    with torch.inference_mode():
        for name in leaders:
            fly_with_twin(name, warmup)
        for r in range(rounds):
            for name in leaders[r % len(leaders):] + leaders[:r % len(leaders)]:
                own, twin = fly_with_twin(name, steps)
                samples[name].append(own)
                if twin is not None:
                    samples[twin_of[name]].append(twin)
    return samples


def print_paired(samples: dict[str, list[float]], width: int = 52, title: str = "configuration",
                 twin_of: dict[str, str] | None = None) -> None:
    """Each configuration's minimum and median step time and the median over rounds of its
    difference with the bare env's (the first) round, in ms and as a share of the bare step;
    each stack with a same-traffic twin (``twin_of``: stack -> twin) also gets the median of
    its difference with its twin's round, as a share of the twin's step."""
    bare = next(iter(samples.values()))
    twin_of = twin_of or {}

    def paired(times: list[float], base: list[float]) -> tuple[float, float]:
        difference = statistics.median(t - b for t, b in zip(times, base, strict=True))
        return difference, 100.0 * difference / statistics.median(base)

    print(f"{title:{width}s} {'min ms':>8s} {'median':>8s} {'paired +ms':>11s} {'paired %':>9s}"
          + (f" {'vs twin +ms':>12s} {'vs twin %':>10s}" if twin_of else ""))
    for name, times in samples.items():
        line = f"{name:{width}s} {min(times):8.3f} {statistics.median(times):8.3f}"
        line += "{:+11.3f} {:+8.1f}%".format(*paired(times, bare))
        if name in twin_of:
            line += " {:+12.3f} {:+9.1f}%".format(*paired(times, samples[twin_of[name]]))
        print(line)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--warmup", type=int, default=400, help="steps into dense traffic")
    parser.add_argument("--rounds", type=int, default=30)
    parser.add_argument("--steps", type=int, default=10, help="sustained steps per stack per round")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--given", action="store_true",
                        help="also time each stack given to the simulator (UASSepTorchEnv(stages=...))")
    parser.add_argument("--no-twins", action="store_true",
                        help="leave out the same-traffic twins of the stacks with an action filter")
    parser.add_argument("--stacks", default=",".join(STACKS),
                        help=f"comma-separated stacks to pair with the bare step, of: {', '.join(STACKS)}")
    args = parser.parse_args()
    stacks = tuple(name.strip() for name in args.stacks.split(",") if name.strip())
    unknown = [name for name in stacks if name not in STACKS]
    if unknown:
        parser.error(f"unknown --stacks {unknown}; choose from {list(STACKS)}")
    torch.set_num_threads(args.threads)
    samples, twin_of = measure(args.batch, args.warmup, args.rounds, args.steps, stacks, args.given,
                               not args.no_twins)
    print(f"torch {torch.__version__}, {args.threads} thread(s), B = {args.batch}, {args.rounds} rounds x "
          f"{args.steps} steps after {args.warmup} warm-up steps")
    print_paired(samples, width=64, twin_of=twin_of)


if __name__ == "__main__":
    main()
