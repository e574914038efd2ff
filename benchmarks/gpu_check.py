"""The prepared GPU check: CUDA beside CPU for the env, a stage stack, a sweep slice and
training, and CUDA's results checked against the CPU's on short rollouts.

    python benchmarks/gpu_check.py               # on a machine with one CUDA GPU, <= 5 min
    python benchmarks/gpu_check.py --dry-run     # CPU only, tiny sizes, < 60 s (CI)

Two parts, each printed as a table:

1. **Consistency** (first, so a broken device path shows before any timing): the same
   seeded rollout on CPU (the default kernel, fused on the CPU) and on the device (the
   torch kernel, the only one off the CPU):

   * *bare env, scripted actions*: ``--check-rows`` rows flying the same action codes
     (drawn on the CPU from a seeded generator) for ``--check-steps`` steps. Passes when
     the active masks are equal at every step, ``max |position_cpu - position_dev| <=
     POSITION_TOL_M`` over all steps, and the NMAC counts per row are equal;
   * *paper stack, shipped PPO policy*: adversarial degradation (R = 0.5) then the CBF
     action filter (R_max = 0.5), with the deterministic shipped policy acting on each
     device's own observations. A float-rounding difference can flip a near-tie action, so
     this one passes when at least ``ACTION_AGREEMENT`` of the active aircraft's actions
     agree and the NMAC counts per row are equal.

2. **Throughput**, CPU (one thread) beside the device: ``UASSepTorchEnv`` agent-steps/s
   with random actions at each batch size; the same under the paper stack; one sweep chunk
   of the paper sweep (observation filter, the first ``rows`` units; the shipped policy;
   episodes to their end, :func:`uas_sep_env.apps.experiments.runner.run_chunk`); and PPO
   training (:func:`uas_sep_env.apps.training.train`, ``TrainConfig(device=...)``), in frames
   per second of the learner (collection + update) between its second and last iteration.

``--dry-run`` runs the same code paths on the CPU only with tiny sizes: the device side is a
second CPU run with ``kernel="torch"`` and the stages' fused CPU kernels switched off (the
code paths CUDA takes), and the output says so.
The exit status is 1 when a consistency check fails or a section raises (the error is
printed and the other sections still run). Nothing is asserted about speed.
"""

from __future__ import annotations

import argparse
import contextlib
import tempfile
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import torch
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import step_mdp

POSITION_TOL_M = 0.05
"""Largest position difference (m) between CPU and device over the scripted rollout."""

ACTION_AGREEMENT = 0.99
"""Share of active aircraft-steps whose action must agree under the policy rollout."""


@dataclass(frozen=True)
class Sizes:
    """How big each measurement is."""

    check_rows: int
    check_steps: int
    env_batches: tuple[int, ...]
    env_steps: int
    stack_batches: tuple[int, ...]
    stack_steps: int
    sweep_rows: int
    train_envs: int
    train_rollout: int
    train_iterations: int


FULL = Sizes(8, 600, (256, 4096), 300, (256, 4096), 200, 256, 64, 32, 6)
DRY = Sizes(2, 20, (4,), 20, (4,), 10, 1, 2, 4, 3)


@dataclass(frozen=True)
class Side:
    """One side of the comparison: a device and the simulator kernel it runs."""

    label: str
    device: str
    kernel: str

    def sync(self) -> None:
        if self.device.startswith("cuda"):
            torch.cuda.synchronize()

    @contextlib.contextmanager
    def active(self) -> Iterator[None]:
        """Run this side's code paths: with ``kernel="torch"`` on the CPU (the dry run's
        stand-in for CUDA) the stages' fused CPU kernels are switched off too, so the
        filters take the torch path they take on a GPU (they choose by device)."""
        if self.kernel != "torch" or self.device != "cpu":
            yield
            return
        import uas_sep_env.filters.cbf as cbf
        import uas_sep_env.filters.degradation as degradation
        import uas_sep_env.filters.worst_case as worst_case

        modules = (cbf, degradation, worst_case)
        saved = [m.use_fused for m in modules]
        for m in modules:
            m.use_fused = _never_fused
        try:
            yield
        finally:
            for m, fn in zip(modules, saved, strict=True):
                m.use_fused = fn


def _never_fused(kernel: str, *args: Any, **kwargs: Any) -> bool:
    if kernel == "fused":
        raise ValueError("kernel='fused' is switched off in the dry run's torch-path side")
    return False


# ---------------------------------------------------------------------- consistency
def _paper_stack(r: float = 0.5, r_max: float = 0.5) -> list[Any]:
    from uas_sep_env.filters import CBFActionFilterTransform, GNSSDegradationTransform

    return [GNSSDegradationTransform(r, model="adversarial"), CBFActionFilterTransform(r_max)]


def _env(side: Side, rows: int, stack: bool, seed: int = 0) -> Any:
    from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv

    base = UASSepTorchEnv(num_envs=rows, device=side.device, kernel=side.kernel, seed=seed,
                          validate_actions=False)
    return TransformedEnv(base, Compose(*_paper_stack())) if stack else base


def _policy_on(device: str) -> Any:
    from uas_sep_env.baselines.ppo import load_shipped_policy

    policy = load_shipped_policy()
    policy.network = policy.network.to(device)
    return policy


def scripted_rollout(side: Side, rows: int, steps: int) -> dict[str, Any]:
    """Positions, active masks and NMAC counts of a rollout under seeded action codes."""
    env = _env(side, rows, stack=False)
    g = torch.Generator().manual_seed(0)
    td = env.reset()
    positions, actives = [], []
    with torch.inference_mode():
        for _ in range(steps):
            td["agents", "action"] = torch.randint(0, 3, (rows, env.n_flights), generator=g).to(side.device)
            td = step_mdp(env.step(td), keep_other=True)
            positions.append(env.airspace.position_m.cpu().clone())
            actives.append(env.airspace.active.cpu().clone())
    stats = env.airspace.episode_stats(torch.arange(rows, device=side.device))
    return {"position": torch.stack(positions), "active": torch.stack(actives),
            "nmac": stats["nmac_count"].cpu()}


def policy_rollout(side: Side, rows: int, steps: int) -> dict[str, Any]:
    """Actions, active masks and NMAC counts of the shipped policy under the paper stack."""
    env = _env(side, rows, stack=True)
    policy = _policy_on(side.device)
    td = env.reset()
    actions, actives = [], []
    with torch.inference_mode():
        for _ in range(steps):
            td = policy(td)
            actions.append(td["agents", "action"].cpu().clone())
            actives.append(td["agents", "active"].reshape(rows, -1).cpu().clone())
            td = step_mdp(env.step(td), keep_other=True)
    stats = env.base_env.airspace.episode_stats(torch.arange(rows, device=side.device))
    return {"action": torch.stack(actions), "active": torch.stack(actives), "nmac": stats["nmac_count"].cpu()}


def check_scripted(ref: Side, dev: Side, sizes: Sizes) -> tuple[bool, str]:
    a, b = (_on(s, scripted_rollout, s, sizes.check_rows, sizes.check_steps) for s in (ref, dev))
    same_active = bool(torch.equal(a["active"], b["active"]))
    gap = float((a["position"] - b["position"]).abs().max())
    same_nmac = bool(torch.equal(a["nmac"], b["nmac"]))
    ok = same_active and gap <= POSITION_TOL_M and same_nmac
    return ok, (f"active masks equal: {same_active}; max |dposition| {gap:.2e} m (tol {POSITION_TOL_M}); "
                f"NMAC per row {a['nmac'].tolist()} vs {b['nmac'].tolist()}")


def check_policy(ref: Side, dev: Side, sizes: Sizes) -> tuple[bool, str]:
    a, b = (_on(s, policy_rollout, s, sizes.check_rows, sizes.check_steps) for s in (ref, dev))
    active = a["active"] & b["active"]
    agree = float((a["action"] == b["action"])[active].float().mean()) if bool(active.any()) else 1.0
    same_nmac = bool(torch.equal(a["nmac"], b["nmac"]))
    ok = agree >= ACTION_AGREEMENT and same_nmac
    return ok, (f"actions agree on {100 * agree:.3f} % of active aircraft-steps (need "
                f"{100 * ACTION_AGREEMENT:g} %); NMAC per row {a['nmac'].tolist()} vs {b['nmac'].tolist()}")


# ---------------------------------------------------------------------- throughput
def _on(side: Side, fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` with ``side``'s code paths active."""
    with side.active():
        return fn(*args)


def env_rate(side: Side, rows: int, steps: int, stack: bool) -> float:
    """Agent-steps/s of random actions, auto-resetting finished rows, after 5 warm-up steps."""
    env = _env(side, rows, stack=stack)
    g = torch.Generator(device=side.device).manual_seed(0)
    n = (env.base_env if stack else env).n_flights
    td = env.reset()
    agent_steps = 0
    with torch.inference_mode():
        for i in range(steps + 5):
            if i == 5:
                side.sync()
                start, agent_steps = time.perf_counter(), 0
            td["agents", "action"] = torch.randint(0, 3, (rows, n), generator=g, device=side.device)
            agent_steps += int(td["agents", "active"].sum())
            _, td = env.step_and_maybe_reset(td)
    side.sync()
    return agent_steps / (time.perf_counter() - start)


def sweep_rate(side: Side, rows: int) -> tuple[float, float]:
    """``(agent-steps/s, loop s)`` of the first ``rows`` units of the paper sweep's first
    observation-filter chunk (the shipped policy, episodes to their end)."""
    from uas_sep_env.apps.experiments import load_sweep, plan_chunks
    from uas_sep_env.apps.experiments.runner import run_chunk

    definition = load_sweep("paper").with_overrides(episodes=max(1, -(-rows // 119)))
    chunk = next(c for c in plan_chunks(definition, set(), 512) if c.filter == "observation")
    chunk = replace(chunk, units=chunk.units[:rows])
    policy = _policy_on(side.device)
    result = run_chunk(chunk, definition, policy, lambda records: None, device=side.device, kernel=side.kernel)
    side.sync()
    return result.agent_steps / result.wall_s, result.wall_s


def _tiny_scenario() -> Any:
    """Two crossing 2 km routes, three flights each: a short episode for the dry run's screen."""
    from uas_sep_env.scenario import Route, Scenario

    return Scenario(name="tiny", routes=(Route("we", ((-1000.0, 0.0), (1000.0, 0.0)), 3),
                                         Route("sn", ((0.0, -1000.0), (0.0, 1000.0)), 3)),
                    spawn_window_s=120.0, min_spawn_spacing_m=150.0, time_limit_s=600)


def train_rate(side: Side, sizes: Sizes, tiny: bool) -> float:
    """Learner frames/s (collection + PPO update) between the second and the last iteration
    (``tiny``: on a two-route scenario, for the dry run)."""
    import csv

    from uas_sep_env.apps.training import TrainConfig, train

    with tempfile.TemporaryDirectory() as tmp:
        config = TrainConfig(num_envs=sizes.train_envs, rollout_steps=sizes.train_rollout,
                             iterations=sizes.train_iterations, max_wall_time_s=None, eval_every=10_000,
                             eval_episodes=1, confirm_candidates=0, final_eval_episodes=0,
                             minibatch_size=max(64, sizes.train_envs * sizes.train_rollout * 8),
                             device=side.device, kernel=side.kernel, out_dir=tmp, progress=False)
        scenario = _tiny_scenario() if tiny else None
        train(config, scenario=scenario, eval_scenario=scenario)
        with (Path(tmp) / "metrics.csv").open(newline="") as fh:
            rows = list(csv.DictReader(fh))
    # Row k's wall time is written after iteration k (the last one includes its screen).
    first, last = float(rows[0]["wall_time_s"]), float(rows[-2]["wall_time_s"])
    frames = (len(rows) - 2) * sizes.train_envs * sizes.train_rollout
    return frames / (last - first) if last > first else float("nan")


# ---------------------------------------------------------------------- driver
def _section(title: str, run: Callable[[], str], failures: list[str]) -> None:
    start = time.perf_counter()
    try:
        text = run()
    except Exception:  # noqa: BLE001 - report and go on with the other sections
        failures.append(title)
        text = "FAILED with\n" + traceback.format_exc()
    print(f"  {title:<44} {text}  [{time.perf_counter() - start:.1f} s]", flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dry-run", action="store_true", help="CPU only, tiny sizes (CI)")
    parser.add_argument("--device", default="cuda", help="the device side (default cuda)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    sizes = DRY if args.dry_run else FULL
    ref = Side("cpu", "cpu", "auto")
    if args.dry_run:
        dev = Side("cpu (torch kernel)", "cpu", "torch")
        print("DRY RUN: no GPU is used; the device side is a second CPU run with kernel='torch' "
              "and the stages' fused CPU kernels off (the code paths CUDA takes); tiny sizes, so the rates "
              "mean nothing")
    else:
        if args.device.startswith("cuda") and not torch.cuda.is_available():
            raise SystemExit("CUDA is not available here; use --dry-run for the CPU-only check")
        dev = Side(args.device, args.device, "auto")
        name = torch.cuda.get_device_name(args.device) if args.device.startswith("cuda") else args.device
        print(f"device {args.device}: {name}")
    print(f"torch {torch.__version__}, CPU side 1 thread; sizes {sizes}")
    failures: list[str] = []
    print("consistency (CPU vs device, same seeds):")
    for title, check in (("bare env, scripted actions", check_scripted),
                         ("paper stack, shipped PPO policy", check_policy)):
        def run(check: Callable[..., tuple[bool, str]] = check, title: str = title) -> str:
            ok, text = check(ref, dev, sizes)
            if not ok:
                failures.append(title)
            return ("PASS  " if ok else "FAIL  ") + text
        _section(title, run, failures)
    print(f"throughput ({ref.label} | {dev.label}):")
    for b in sizes.env_batches:
        _section(f"env, B = {b} (agent-steps/s)",
                 lambda b=b: " | ".join(f"{_on(s, env_rate, s, b, sizes.env_steps, False):,.0f}" for s in (ref, dev)),
                 failures)
    for b in sizes.stack_batches:
        _section(f"paper stack, B = {b} (agent-steps/s)",
                 lambda b=b: " | ".join(f"{_on(s, env_rate, s, b, sizes.stack_steps, True):,.0f}" for s in (ref, dev)),
                 failures)

    def sweep() -> str:
        cells = [_on(s, sweep_rate, s, sizes.sweep_rows) for s in (ref, dev)]
        return " | ".join(f"{rate:,.0f} ({wall:.1f} s loop)" for rate, wall in cells)
    _section(f"sweep slice, {sizes.sweep_rows} rows (agent-steps/s)", sweep, failures)
    _section(f"training, {sizes.train_envs} x {sizes.train_rollout} frames/it (frames/s)",
             lambda: " | ".join(f"{_on(s, train_rate, s, sizes, args.dry_run):,.0f}" for s in (ref, dev)), failures)
    print("all checks passed" if not failures else f"FAILED: {', '.join(failures)}")
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
