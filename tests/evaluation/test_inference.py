"""The runner's policy call: the deterministic PPO policy's codes, bit for bit, from the
flying aircraft's logits only; any other policy untouched."""

from __future__ import annotations

import pytest
import torch
from uas_sep_env.baselines import HoldSpeed
from uas_sep_env.baselines.ppo import PPOPolicy, load_shipped_policy

from uas_sep_env import UASSepTorchEnv
from uas_sep_env.evaluation.inference import runner_policy
from uas_sep_env.keys import ACTION_KEY, ACTIVE_KEY, OBSERVATION_KEY


def _observations(steps: int = 160, rows: int = 4) -> list:
    """Tensordicts a policy sees in a few seeded episodes (empty slots included)."""
    env = UASSepTorchEnv(num_envs=rows, seed=11)
    policy = load_shipped_policy()
    td, out = env.reset(), []
    for step in range(steps):
        td = env.step(policy(td))["next"]
        if step % 20 == 0:
            out.append(td.clone())
    return out


@pytest.mark.parametrize("compiled", [False, True])
def test_same_codes_as_the_policy(compiled: bool) -> None:
    policy = load_shipped_policy()
    if compiled:
        policy.network = torch.compile(policy.network, dynamic=True, options={"freezing": True})
    fast = runner_policy(policy)
    assert fast is not policy
    flying = 0
    with torch.inference_mode():
        for td in _observations():
            active = td.get(ACTIVE_KEY).squeeze(-1)
            assert (~active).any()                                  # empty slots: code 0 as the policy gives
            expected = policy(td.clone()).get(ACTION_KEY)
            got = fast(td.clone()).get(ACTION_KEY)
            assert got.dtype == expected.dtype and torch.equal(got, expected)
            flying += int(active.sum())
    assert flying > 100


def test_other_policies_are_returned_unchanged() -> None:
    hold = HoldSpeed()
    assert runner_policy(hold) is hold
    policy = load_shipped_policy()
    sampled = PPOPolicy(policy.network, deterministic=False)
    assert runner_policy(sampled) is sampled


def test_a_wrong_row_length_is_refused_as_the_policy_refuses_it() -> None:
    td = _observations(steps=1)[0]
    td.set(OBSERVATION_KEY, td.get(OBSERVATION_KEY)[..., :-1])
    with pytest.raises(ValueError, match="features"):
        runner_policy(load_shipped_policy())(td)
