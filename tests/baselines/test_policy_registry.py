"""The policy registry: names, checkpoint files, module:attribute, clear errors."""

from __future__ import annotations

import pytest
from uas_sep_env.baselines import HoldSpeed, RuleBasedPolicy
from uas_sep_env.baselines.ppo import PPOPolicy, make_networks
from uas_sep_env.baselines.registry import make_policy, policy_names

from uas_sep_env.layout import ObservationLayout

LAYOUT = ObservationLayout()


def test_names() -> None:
    assert {"ppo", "ppo-robust", "hold", "random", "rule"} <= set(policy_names())
    assert isinstance(make_policy("hold", LAYOUT), HoldSpeed)
    assert isinstance(make_policy("rule", LAYOUT), RuleBasedPolicy)
    nominal, robust = make_policy("ppo", LAYOUT), make_policy("ppo-robust", LAYOUT)
    assert isinstance(nominal, PPOPolicy) and isinstance(robust, PPOPolicy)
    weights = [p.network.state_dict()["head.2.bias"] for p in (nominal, robust)]
    assert not weights[0].equal(weights[1])  # two different networks


def test_ppo_lagrangian_is_registered_and_its_own_network() -> None:
    import torch
    from uas_sep_env.baselines.ppo import shipped_checkpoint_path

    payload = torch.load(shipped_checkpoint_path("ppo_lagrangian.pt"), map_location="cpu", weights_only=True)
    assert payload["extra"]["lagrangian"]["cost_limit"] >= 0
    assert "ppo-lagrangian" in policy_names()
    policies = [make_policy(name, LAYOUT) for name in ("ppo", "ppo-robust", "ppo-lagrangian")]
    assert all(isinstance(p, PPOPolicy) for p in policies)
    weights = [p.network.state_dict()["head.2.bias"] for p in policies]
    assert not weights[2].equal(weights[0]) and not weights[2].equal(weights[1])


def test_checkpoint_file(tmp_path) -> None:  # type: ignore[no-untyped-def]
    actor, critic = make_networks(LAYOUT)
    path = PPOPolicy(actor, critic).save(tmp_path / "p.pt")
    policy = make_policy(str(path), LAYOUT, sample=True, seed=3)
    assert isinstance(policy, PPOPolicy) and not policy.deterministic


def test_module_attribute_forms() -> None:
    assert isinstance(make_policy("uas_sep_env.baselines:HoldSpeed", LAYOUT), HoldSpeed)  # a class
    assert callable(make_policy("uas_sep_env.baselines.policies:HoldSpeed", LAYOUT))


@pytest.mark.parametrize(("spec", "error", "match"), [
    ("nobody", ValueError, "unknown policy"), ("", TypeError, "non-empty"),
    ("uas_sep_env.baselines:Nope", ValueError, "no attribute"), ("nowhere:x", ImportError, "cannot import"),
    ("missing.pt", FileNotFoundError, "not found"), ("uas_sep_env.layout:MAX_SPEED_MPS", TypeError, "not callable"),
])
def test_errors(spec: str, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        make_policy(spec, LAYOUT)
