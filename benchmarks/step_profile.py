"""Where a simulator step spends its time: per-phase wall time and torch operator counts.

Warms the default 65-flight scenario up to dense traffic (hold actions), then times each
phase of :meth:`uas_sep_env.simulator.core.BatchedAirspace.step` on that state (the same pure functions
the step calls, in its order), the whole step, and for ``B = 1`` the Gymnasium adapter around
it (``UASSep-v0.step`` minus the core step). Operator counts are the ATen calls dispatched
per phase (counted with a dispatch mode, so they do not depend on the machine's load); wall
times are the median over ``--repeats`` calls. Nothing here is asserted.

    python benchmarks/step_profile.py [--batches 1 256] [--warmup 600] [--repeats 200]
                                      [--threads 1]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch.utils._python_dispatch import TorchDispatchMode


class _CountOps(TorchDispatchMode):
    """Counts the ATen operators dispatched while active."""

    def __init__(self) -> None:
        super().__init__()
        self.count = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):  # type: ignore[no-untyped-def]
        self.count += 1
        return func(*args, **(kwargs or {}))


def _ops(fn: Callable[[], Any]) -> int:
    with _CountOps() as mode:
        fn()
    return mode.count


def _median_us(fn: Callable[[], Any], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e6 * statistics.median(times)


def _warm_airspace(num_envs: int, warmup: int, kernel: str) -> Any:
    from uas_sep_env.scenario import default_scenario
    from uas_sep_env.simulator.core import BatchedAirspace

    sim = BatchedAirspace(default_scenario(), num_envs=num_envs, kernel=kernel)
    sim.seed(0)
    sim.reset()
    hold = torch.ones(num_envs, sim.n_flights, dtype=torch.long)
    for _ in range(warmup):
        sim.step(hold)
    return sim


def _fused_motion(sim: Any, hold: torch.Tensor) -> Any:
    """The motion kernel on the simulator's state, with copies of the two arrays it updates
    in place (clock, speed-change counter), so profiling leaves the state as it was."""
    from uas_sep_env.simulator import motion_kernel
    from uas_sep_env.simulator.core import _MOTION_STATE
    from uas_sep_env.simulator.host_state import host_arrays

    state = dict(zip(_MOTION_STATE, host_arrays(sim, _MOTION_STATE), strict=True))
    state["time_s"], state["speed_changes"] = state["time_s"].copy(), state["speed_changes"].copy()
    return motion_kernel.advance_rows(hold.numpy(), *state.values())


def phases(sim: Any) -> dict[str, Callable[[], Any]]:
    """The step's phases as callables on the simulator's current state (side-effect free
    except the safety tracker's counters, which a profile run may change)."""
    from uas_sep_env.reward import StepOutcome
    from uas_sep_env.routes import position_and_heading
    from uas_sep_env.simulator.dynamics import action_to_speed_change, next_speed

    hold = torch.ones(sim.num_envs, sim.n_flights, dtype=torch.long)
    pairs = sim._sense().pairs
    change = action_to_speed_change(hold, sim.dtype)
    nmac = sim.safety.update(pairs)
    outcome = StepOutcome(
        nearest_separation_m=sim.nearest_separation_m, speed_change=change, acted=sim.active,
        speed_mps=sim.speed_mps, nmac_started=nmac.per_aircraft, arrived=torch.zeros_like(sim.active),
        nmac_started_count=nmac.count,
    )
    if sim.kernel == "fused":
        return {"motion (fused: speed law, move, spawns, route)": lambda: _fused_motion(sim, hold),
                **_fused_phases(sim, outcome)}
    return {
        "dynamics (speed law, along-track)": lambda: torch.addcmul(
            sim.along_m, next_speed(sim.speed_mps, action_to_speed_change(hold, sim.dtype)),
            sim.active.to(sim.dtype)),
        "route geometry (position, heading)": lambda: position_and_heading(
            sim.segments, sim.segment_end_m, torch.minimum(sim.along_m, sim.route_length_m)),
        "sensing (torch: pairs, slots, rows)": sim._sense,
        "safety tracker (NMAC, min separation)": lambda: sim.safety.update(pairs),
        "reward and cost": lambda: (sim.reward_fn(outcome), sim.cost_fn(outcome)),
    }


def _fused_phases(sim: Any, outcome: Any) -> dict[str, Callable[[], Any]]:
    """The fused step's kernels after the motion one, on NumPy views of the state (as
    :meth:`BatchedAirspace._step_fused` passes them)."""
    from uas_sep_env.simulator import outcome_kernel
    from uas_sep_env.simulator.host_state import host_array
    from uas_sep_env.simulator.sensing import sense_arrays

    def host(name: str) -> Any:
        return host_array(sim, name)

    to_goal = (sim.route_length_m - torch.minimum(sim.along_m, sim.route_length_m)).numpy()
    own = (host("speed_mps"), host("heading_rad"), to_goal, host("previous_action"))
    pairs = sense_arrays(sim.layout, host("position_m"), host("active"), *own).pairs[:4]
    arrays = [x.numpy() for x in (outcome.nearest_separation_m, outcome.speed_change, outcome.acted,
                                  outcome.speed_mps, outcome.nmac_started, outcome.nmac_count, outcome.arrived)]
    phases = {
        "sensing (fused: pairs, slots, rows)": lambda: sense_arrays(
            sim.layout, host("position_m"), host("active"), *own, sim._buffers),
        "safety tracker (NMAC, min separation)": lambda: sim.safety.update_arrays(*pairs),
    }
    if sim._outcome_coefficients is None:
        phases["reward and cost"] = lambda: (sim.reward_fn(outcome), sim.cost_fn(outcome))
    else:
        phases["reward and cost (fused)"] = lambda: outcome_kernel.reward_and_cost(
            sim._outcome_coefficients, *arrays)
    return phases


def profile_core(num_envs: int, warmup: int, repeats: int, kernel: str) -> None:
    sim = _warm_airspace(num_envs, warmup, kernel)
    flying = float(sim.active.sum()) / num_envs
    print(f"\nBatchedAirspace, B = {num_envs}, kernel {sim.kernel!r}, "
          f"{flying:.1f} aircraft flying per row after {warmup} s")
    print(f"{'phase':<42}{'ATen ops':>9}{'median us':>11}{'share':>8}")
    table = [(name, _ops(fn), _median_us(fn, repeats)) for name, fn in phases(sim).items()]
    hold = torch.ones(num_envs, sim.n_flights, dtype=torch.long)
    step_ops = _ops(lambda: sim.step(hold))
    step_us = _median_us(lambda: sim.step(hold), repeats)
    for name, ops, us in table:
        print(f"{name:<42}{ops:>9}{us:>11.1f}{us / step_us:>8.0%}")
    print(f"{'whole step':<42}{step_ops:>9}{step_us:>11.1f}{1:>8.0%}")
    print(f"-> {flying * num_envs / step_us * 1e6:,.0f} agent-steps/s at this traffic")


def profile_gym(warmup: int, repeats: int, kernel: str) -> None:
    import gymnasium as gym

    import uas_sep_env  # noqa: F401

    env = gym.make("UASSep-v0", kernel=kernel)
    env.reset(seed=0)
    hold = np.ones(65, dtype=np.int64)
    for _ in range(warmup):
        env.step(hold)
    airspace = env.unwrapped.airspace
    flying = float(airspace.active.sum())
    codes = torch.ones(1, airspace.n_flights, dtype=torch.long)
    env_us = _median_us(lambda: env.step(hold), repeats)
    core_us = _median_us(lambda: airspace.step(codes), repeats)
    env_ops, core_ops = _ops(lambda: env.step(hold)), _ops(lambda: airspace.step(codes))
    print(f"\nUASSep-v0 (gymnasium.make), {flying:.0f} aircraft flying")
    print(f"{'part':<42}{'ATen ops':>9}{'median us':>11}{'share':>8}")
    print(f"{'core step (BatchedAirspace, B = 1)':<42}{core_ops:>9}{core_us:>11.1f}{core_us / env_us:>8.0%}")
    print(f"{'adapter (validation, info, NumPy copies)':<42}{env_ops - core_ops:>9}{env_us - core_us:>11.1f}"
          f"{(env_us - core_us) / env_us:>8.0%}")
    print(f"{'env.step':<42}{env_ops:>9}{env_us:>11.1f}{1:>8.0%}")
    print(f"-> {flying / env_us * 1e6:,.0f} agent-steps/s at this traffic; "
          f"{env_us / max(env_ops, 1):.1f} us per ATen op")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 256])
    parser.add_argument("--warmup", type=int, default=600, help="simulated seconds before profiling")
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--kernel", default="auto", choices=["auto", "torch", "fused"],
                        help="the simulator's implementation (equal outputs)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s)")
    profile_gym(args.warmup, args.repeats, args.kernel)
    for b in args.batches:
        profile_core(b, args.warmup, max(args.repeats // max(b // 64, 1), 10), args.kernel)


if __name__ == "__main__":
    main()
