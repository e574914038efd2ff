"""The shipped checkpoints: the registry, weights-only loading and the metadata digests."""

from __future__ import annotations

import hashlib
import json

import pytest
import torch
from uas_sep_env.baselines.ppo import (
    SHIPPED_CHECKPOINTS,
    PPOPolicy,
    load_checkpoint,
    load_shipped_policy,
    shipped_checkpoint_path,
)

from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv


def test_registry_defaults_and_unknown_names() -> None:
    assert shipped_checkpoint_path() == shipped_checkpoint_path("ppo_nominal.pt")
    assert shipped_checkpoint_path("ppo_robust.pt").name == "ppo_robust.pt"
    with pytest.raises(ValueError, match="ppo_robust.pt"):
        shipped_checkpoint_path("ppo_best.pt")
    with pytest.raises(ValueError, match="unknown shipped checkpoint"):
        load_shipped_policy(name="../ppo_nominal.pt")


@pytest.mark.parametrize("name", sorted(SHIPPED_CHECKPOINTS))
def test_shipped_checkpoint_loads_weights_only_and_matches_its_metadata(name: str) -> None:
    path = shipped_checkpoint_path(name)
    assert path.is_file(), f"{name} is registered but not shipped"
    payload = torch.load(path, map_location="cpu", weights_only=True)
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["checkpoint"] == name
    assert meta["digest_sha256"] == payload["digest"]  # the weights' recorded digest
    if "file_sha256" in meta:
        assert meta["file_sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    load_checkpoint(path)  # recomputes the weights digest: untampered
    env = UASSepTorchEnv(num_envs=1)
    policy = load_shipped_policy(env.layout, name=name)
    assert isinstance(policy, PPOPolicy)
    td = policy(env.reset())
    assert td.get(("agents", "action")).shape == (1, env.n_flights)


def test_robust_metadata_records_lineage_and_selection() -> None:
    meta = json.loads(shipped_checkpoint_path("ppo_robust.pt").with_suffix(".json").read_text())
    assert meta["lineage"] and all(stage["config"]["degradation_r"] is not None for stage in meta["lineage"])
    assert meta["lineage"][-1]["config"]["degradation_model"] == "probabilistic"
    selection = meta["selection"]
    assert selection["episodes"] >= 100 and selection["seed"] >= 2_000_000
    assert {"nominal", "R1", "R0.5"} <= set(selection["conditions"])


def test_lagrangian_metadata_records_lineage_constraint_and_selection() -> None:
    meta = json.loads(shipped_checkpoint_path("ppo_lagrangian.pt").with_suffix(".json").read_text())
    (stage,) = meta["lineage"]
    config = stage["config"]
    assert config["cost_limit"] is not None and config["init_checkpoint"].endswith("ppo_nominal.pt")
    assert config["degradation_r"] == 1.0 and config["degradation_row_fraction"] == 0.5
    assert meta["lagrangian"]["cost_limit"] == config["cost_limit"]
    assert meta["lagrangian"]["final_multiplier"] >= 0 and meta["lagrangian"]["multiplier_trace_every_10"]
    selection = meta["selection"]
    assert selection["seed"] >= 2_000_000 and {"nominal", "R1", "R0.5"} <= set(selection["conditions"])
    assert meta["selected_at"]["iteration"] == selection["chosen_iteration"]
    assert any(c["iteration"] == selection["chosen_iteration"] for c in stage["confirmation_candidates"])
