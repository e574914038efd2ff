"""The policy call of the episode runner, with the deterministic PPO policy's arg-max taken
over the flying aircraft only.

``PPOPolicy(td)`` scatters the network's logits of the flying aircraft into a zero
``(B, N, 3)`` table and takes the arg-max over every slot (an empty slot's zeros give code
0). :func:`runner_policy` gives the same codes from the same network call -- its logits
are those of the flying aircraft, computed once -- without the ``(B, N, 3)`` table: the
arg-max of each flying aircraft's logits goes straight into a ``(B, N)`` code table of
zeros; the flying rows are gathered by flat index (``index_select``), not by a boolean
mask. In a 510-row sweep chunk (~33 k slots, ~20 k flying at the peak) that is ~1-2 ms a
step of tensor traffic less.
Any other policy (sampled PPO, the rule-based and random ones, a user's callable) is
returned as it is.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from tensordict import TensorDictBase

from uas_sep_env.keys import ACTION_KEY, ACTIVE_KEY, OBSERVATION_KEY

__all__ = ["runner_policy"]

TensorDictPolicy = Callable[[TensorDictBase], TensorDictBase]


def runner_policy(policy: Any) -> TensorDictPolicy:
    """``policy`` as the episode runner calls it: a deterministic
    :class:`~uas_sep_env.baselines.ppo.PPOPolicy` as the same function of the TensorDict
    (same codes, bit for bit), reading only the flying aircraft's logits; anything else
    unchanged."""
    from uas_sep_env.baselines.ppo import PPOPolicy

    if not isinstance(policy, PPOPolicy) or not policy.deterministic:
        return policy
    network = policy.network
    features = network.layout.size

    def act(td: TensorDictBase) -> TensorDictBase:
        observation = td.get(OBSERVATION_KEY)
        if observation.ndim < 2 or observation.shape[-1] != features:
            policy._check_rows(observation)  # the policy's own error message
        slots = observation.shape[:-1]
        flat = observation.reshape(-1, observation.shape[-1])
        # Flat indices and index_select / index_copy_: the same rows as a boolean mask, in
        # the same order, at a fraction of the cost of boolean-mask indexing.
        flying = torch.nonzero(td.get(ACTIVE_KEY).reshape(-1)).squeeze(1)
        codes = torch.zeros(flat.shape[0], dtype=torch.long, device=observation.device)
        with torch.no_grad():
            logits = network(flat.index_select(0, flying).to(network.scale.dtype))
            codes.index_copy_(0, flying, logits.argmax(-1))
        td.set(ACTION_KEY, codes.reshape(slots))
        return td

    return act
