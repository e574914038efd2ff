"""The deterministic PPO policy's codes come from the flying aircraft's logits only, and
are bit for bit the arg-max of the zero-filled logit table (``ActiveRows``), eager and
compiled; the row check still applies."""

from __future__ import annotations

import pytest
import torch
from uas_sep_env.baselines.network import ActiveRows
from uas_sep_env.baselines.ppo import PPOPolicy, load_shipped_policy

from uas_sep_env import UASSepTorchEnv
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
def test_same_codes_as_the_arg_max_of_the_zero_filled_logits(compiled: bool) -> None:
    policy = load_shipped_policy()
    if compiled:
        policy.network = torch.compile(policy.network, dynamic=True, options={"freezing": True})
    flying = 0
    with torch.inference_mode():
        for td in _observations():
            active = td.get(ACTIVE_KEY).squeeze(-1)
            assert (~active).any()                                  # empty slots: code 0 as the table gives
            observation = td.get(OBSERVATION_KEY)
            expected = ActiveRows(policy.network)(observation, active).argmax(-1)
            got = policy(td.clone()).get(ACTION_KEY)
            assert got.dtype == expected.dtype and torch.equal(got, expected)
            flying += int(active.sum())
    assert flying > 100


def test_sampled_codes_still_come_from_the_whole_table() -> None:
    policy = load_shipped_policy()
    sampled = PPOPolicy(policy.network, deterministic=False, seed=3)
    td = _observations(steps=41)[-1]
    codes = sampled(td.clone()).get(ACTION_KEY)
    active = td.get(ACTIVE_KEY).squeeze(-1)
    assert codes.shape == active.shape and bool((codes[active] != policy(td.clone()).get(ACTION_KEY)[active]).any())


def test_a_wrong_row_length_is_refused() -> None:
    td = _observations(steps=1)[0]
    td.set(OBSERVATION_KEY, td.get(OBSERVATION_KEY)[..., :-1])
    with pytest.raises(ValueError, match="features"):
        load_shipped_policy()(td)
