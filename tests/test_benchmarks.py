"""The benchmark scripts run (tiny sizes) and print their tables; nothing is timed here."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.mark.parametrize(("script", "args", "expected"), [
    ("step_profile.py", ["--batches", "2", "--warmup", "30", "--repeats", "2"],
     ["sensing (", "whole step", "UASSep-v0 (gymnasium.make)"]),
    ("step_profile.py", ["--batches", "2", "--warmup", "30", "--repeats", "2", "--kernel", "torch"],
     ["sensing (torch", "whole step"]),
    ("env_throughput.py", ["--batches", "2", "--steps", "20", "--threads", "1"],
     ["UASSep-v0 (gymnasium.make)", "BatchedAirspace (core)"]),
    ("stack_step_cost.py", ["--batch", "2", "--warmup", "20", "--rounds", "2", "--steps", "1"],
     ["bare env", "paired +ms", "degradation + CBF + observation filter", "gauss_markov",
      "degradation + CBF · same-traffic twin", "vs twin %"]),
    ("predictive_cost.py", ["--batch", "4", "--warmup", "30", "--rounds", "2", "--steps", "1", "--calls", "1"],
     ["degradation + predictive", "degradation + certified", "predictive: plan kernel", "certified: whole decision",
      "degradation + certified · same-traffic twin"]),
    ("threat_overhead.py", ["--batch", "2", "--warmup", "20", "--rounds", "2", "--steps", "1", "--post-hoc",
                            "--models", "gauss_markov,dropout"],
     ["bare env", "paired %", "gauss_markov [post hoc]", "dropout"]),
    ("gpu_check.py", ["--dry-run"],
     ["DRY RUN", "PASS  active masks equal: True", "sweep slice", "training", "all checks passed"]),
    ("train_profile.py", ["--configs", "recipe:fast15", "--warmup", "1", "--iterations", "1", "--rounds", "1"],
     ["recipe:fast15", "epochs cpu s", "total wall s"]),
    ("sweep_profile.py", ["--rows", "1", "--filters", "none", "action"],
     ["policy", "simulator step", "stage transforms", "action"]),
])
def test_benchmark_script_runs(script: str, args: list[str], expected: list[str]) -> None:
    done = subprocess.run([sys.executable, str(BENCHMARKS / script), *args], capture_output=True, text=True,
                          timeout=300, check=False)
    assert done.returncode == 0, done.stderr
    for text in expected:
        assert text in done.stdout


def test_a_same_traffic_twin_flies_the_states_of_its_action_filter_stack(monkeypatch: pytest.MonkeyPatch) -> None:
    """The twin replays the commands the stack's filter applied, so after the paired rounds
    both simulators hold the same traffic, although the filter overrode the hold commands
    (a bare env under hold flies differently)."""
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    import stack_step_cost
    import torch

    name = "degradation + CBF"
    envs = {"bare env": stack_step_cost.RecordingEnv(num_envs=3, seed=0, validate_actions=False),
            name: stack_step_cost.TransformedEnv(stack_step_cost.RecordingEnv(num_envs=3, seed=0,
                                                                             validate_actions=False),
                                                 stack_step_cost.STACKS[name]()),
            "twin": stack_step_cost.RecordingEnv(num_envs=3, seed=0, validate_actions=False)}
    samples = stack_step_cost.paired_rounds(envs, 3, warmup=200, rounds=3, steps=5, twin_of={name: "twin"})
    assert all(len(times) == 3 for times in samples.values())
    stack, twin, bare = envs[name].base_env.airspace, envs["twin"].airspace, envs["bare env"].airspace
    assert torch.equal(stack.position_m, twin.position_m)
    assert torch.equal(stack.speed_mps, twin.speed_mps)
    assert not torch.equal(stack.speed_mps, bare.speed_mps)  # the filter did override


def test_a_given_stacks_twin_flies_the_states_its_given_filter_applied(monkeypatch: pytest.MonkeyPatch) -> None:
    """For a stack given to the simulator (``stages=``) the env receives the policy's codes and
    the filter acts inside: the twin replays the codes the given filter applied (its report),
    so both simulators hold the same traffic."""
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    import stack_step_cost
    import torch

    name = "degradation + CBF"
    stages = stack_step_cost._stages_of(stack_step_cost.STACKS[name]())
    envs = {"bare env": stack_step_cost.RecordingEnv(num_envs=3, seed=0, validate_actions=False),
            name: stack_step_cost.RecordingEnv(num_envs=3, seed=0, validate_actions=False, stages=stages),
            "twin": stack_step_cost.RecordingEnv(num_envs=3, seed=0, validate_actions=False)}
    stack_step_cost.paired_rounds(envs, 3, warmup=200, rounds=3, steps=5, twin_of={name: "twin"})
    stack, twin, bare = envs[name].airspace, envs["twin"].airspace, envs["bare env"].airspace
    assert torch.equal(stack.position_m, twin.position_m)
    assert torch.equal(stack.speed_mps, twin.speed_mps)
    assert not torch.equal(stack.speed_mps, bare.speed_mps)  # the filter did override
