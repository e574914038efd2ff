"""A sweep worker's heap keeps freed blocks: the policy's activations, freed and allocated
again every forward, reuse their pages instead of faulting fresh ones in (checked in
subprocesses; this process is left as it is)."""

from __future__ import annotations

import subprocess
import sys

import pytest

PROBE = """
import resource, sys, torch
from uas_sep_env.baselines.ppo import load_shipped_policy
from uas_sep_env.apps.experiments.allocator import keep_freed_memory
torch.set_num_threads(1)
applied = keep_freed_memory() if sys.argv[1] == "keep" else None
net = load_shipped_policy().network
layout = net.layout
x = torch.rand(20000, layout.size, generator=torch.Generator().manual_seed(0)) * 100
for k in range(layout.num_intruders):
    valid = torch.rand(20000, generator=torch.Generator().manual_seed(k)) < 0.15
    x[:, layout.intruder_column(k, "valid")] = valid.float()
with torch.inference_mode():
    first = net(x)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(20):
        assert torch.equal(net(x), first)
print(applied, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults(mode: str) -> tuple[str, int]:
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, check=True).stdout
    applied, faults = out.split()
    return applied, int(faults)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc malloc thresholds")
def test_the_policy_reuses_freed_activations_instead_of_faulting_pages_in() -> None:
    applied_default, default = _faults("default")
    applied, kept = _faults("keep")
    assert applied_default == "None" and applied == "True"
    assert kept < 15_000 < default  # measured here: 2-6 k vs 80-300 k minor page faults over 20 forwards
