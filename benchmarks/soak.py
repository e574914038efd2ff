"""Soak test: many agent-steps of random actions under the full stage stack, checking that
nothing goes non-finite and memory stays flat.

Runs a batched ``UASSepTorchEnv`` with adversarial degradation, the CBF action filter and
the observation filter (and optionally every other registered threat model in turn) under
uniformly random actions, with collector-style auto-reset of finished rows, until
``--agent-steps`` flying-aircraft decisions are done. Every step it checks that observations,
rewards, costs and filter reports are finite where they must be and that observations stay
inside the declared spec; every ``--report-every`` steps it prints the process's resident
memory (``/proc/self/status`` VmRSS). A benchmark script, not a unit test: it prints figures
and exits non-zero on a violation.

Usage::

    python benchmarks/soak.py                         # 1 M agent-steps, B = 16
    python benchmarks/soak.py --agent-steps 5000000 --num-envs 256
"""

from __future__ import annotations

import argparse
import sys
import time

import torch
from torchrl.envs import Compose, TransformedEnv

from uas_sep_env import UASSepTorchEnv
from uas_sep_env.filters import CBFActionFilterTransform, GNSSDegradationTransform, ObservationFilterTransform
from uas_sep_env.keys import ACTION_KEY, ACTIVE_KEY, COST_KEY, OBSERVATION_KEY, REWARD_KEY, report_key


def rss_mb() -> float:
    """Resident set size of this process in MB (Linux)."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agent-steps", type=int, default=1_000_000)
    parser.add_argument("--num-envs", type=int, default=16, help="rows (16: episodes end and restart within 1 M)")
    parser.add_argument("--model", default="adversarial", help="threat model of the stack")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--report-every", type=int, default=200)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    env = TransformedEnv(UASSepTorchEnv(num_envs=args.num_envs, seed=args.seed), Compose(
        GNSSDegradationTransform(0.7, model=args.model), CBFActionFilterTransform(0.7),
        ObservationFilterTransform(0.7)))
    spec = env.observation_spec[OBSERVATION_KEY]
    low, high = spec.space.low, spec.space.high
    generator = torch.Generator().manual_seed(args.seed)
    n = env.base_env.n_flights
    done_steps, agent_steps, episodes, step = 0, 0, 0, 0
    memory: list[float] = []
    start = time.perf_counter()
    with torch.inference_mode():
        td = env.reset()
        while agent_steps < args.agent_steps:
            td[ACTION_KEY] = torch.randint(0, 3, (args.num_envs, n), generator=generator)
            agent_steps += int(td[ACTIVE_KEY].sum())
            td, td_next = env.step_and_maybe_reset(td)
            nxt = td["next"]
            obs = nxt[OBSERVATION_KEY]
            problems = []
            if not bool(torch.isfinite(obs).all()):
                problems.append("non-finite observation")
            if not bool(((obs >= low) & (obs <= high)).all()):
                problems.append("observation outside the declared spec")
            for key in (REWARD_KEY, COST_KEY):
                if not bool(torch.isfinite(nxt[key]).all()):
                    problems.append(f"non-finite {key}")
            slack = nxt[report_key("cbf", "slack")]
            if bool(torch.isnan(slack).any()):
                problems.append("NaN CBF slack")
            if problems:
                print(f"step {step}: " + "; ".join(problems))
                return 1
            episodes += int(nxt["done"].sum())
            td = td_next
            step += 1
            if step % args.report_every == 0:
                memory.append(rss_mb())
                print(f"step {step:6d}  agent-steps {agent_steps / 1e6:6.2f} M  episodes {episodes:4d}  "
                      f"RSS {memory[-1]:7.1f} MB")
            done_steps = step
    wall = time.perf_counter() - start
    growth = memory[-1] - memory[len(memory) // 4] if len(memory) >= 4 else float("nan")
    print(f"{agent_steps / 1e6:.2f} M agent-steps in {done_steps} steps, {episodes} episodes, {wall:.0f} s "
          f"({agent_steps / wall / 1e3:.0f} k agent-steps/s): no non-finite value, every observation in spec; "
          f"RSS {memory[0] if memory else float('nan'):.1f} -> {memory[-1] if memory else float('nan'):.1f} MB "
          f"(growth after the first quarter {growth:+.1f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
