"""The package's attention network as a BenchMARL model: actor, IPPO critic, MAPPO critic.

BenchMARL's MLP reads a flat row per slot (world frame: relative east/north, absolute
headings) and, as MAPPO's shared centralised critic, the concatenation of all 65 slots. This
model is the network of the package's own PPO (:class:`~uas_sep_env.baselines.network.AttentionNetwork`:
own block embedded, each valid intruder embedded with it in the ownship frame, attention over
the valid intruders), so a BenchMARL algorithm can be compared with that PPO on the same
network. It reads the env's rows in physical units (the task with
``normalize_observation=False`` and ``observation_frame="world"``: the network scales and
rotates them itself) and runs only on the flying aircraft's rows (an empty slot's row is all
zeros, speed 0; its outputs are zeros, which the masked losses never read).

Roles, as BenchMARL asks for them (``Model`` arguments):

* **actor** (decentralised, shared parameters): the slot's logits from its own row;
* **decentralised critic** (IPPO): the slot's value from its own row;
* **centralised critic** (MAPPO): each flying aircraft's embedding (the attention network with
  an ``embed_dim`` output) and the mean embedding of every flying aircraft of the frame (the
  global state, permutation invariant, so the 65 interchangeable slots need no order); with
  per-agent outputs (``share_param_critic=False``: BenchMARL's way of asking for one value per
  aircraft) each aircraft's value is a head on ``[own embedding, mean embedding]`` (MAPPO's
  agent-specific global state, Yu et al. 2022); with one output per frame
  (``share_param_critic=True``) a head on the mean embedding. One set of weights serves every
  slot in both cases (the slots are interchangeable, as for the actor).

Import this module only where BenchMARL is installed (its own virtual environment).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from benchmarl.models.common import Model, ModelConfig
from tensordict import TensorDictBase
from torch import nn

from uas_sep_env.baselines.network import ActiveRows, AttentionNetwork, Tanh
from uas_sep_env.baselines.ppo import make_networks, save_checkpoint
from uas_sep_env.constants import NUM_ACTIONS
from uas_sep_env.keys import AGENTS
from uas_sep_env.layout import ObservationLayout

__all__ = ["AttentionModel", "AttentionModelConfig", "export_attention_policy"]


class AttentionModel(Model):
    """The attention network as a BenchMARL :class:`~benchmarl.models.common.Model` (see the
    module docstring for its roles).

    Args:
        embed_dim, num_heads: The attention network's size (as ``TrainConfig``'s).
        hold_bias: The actor's initial logit bias towards *hold* (its last layer also starts
            100x smaller), as the package's PPO starts (``make_networks``).
        num_intruders, sensing_range_m, max_distance_to_goal_m: The env's observation layout
            (the network's feature indices and scales).
        **kwargs: BenchMARL's model arguments.
    """

    def __init__(self, embed_dim: int, num_heads: int, hold_bias: float, num_intruders: int,
                 sensing_range_m: float, max_distance_to_goal_m: float, **kwargs: Any) -> None:
        super().__init__(**{k: kwargs.pop(k) for k in (
            "input_spec", "output_spec", "agent_group", "input_has_agent_dim", "n_agents", "centralised",
            "share_params", "device", "action_spec", "model_index", "is_critic")})
        if kwargs:
            raise TypeError(f"unexpected AttentionModel arguments: {sorted(kwargs)}")
        self.layout = ObservationLayout(num_intruders=num_intruders, sensing_range_m=sensing_range_m,
                                        max_distance_to_goal_m=max_distance_to_goal_m)
        outputs = self.output_leaf_spec.shape[-1]
        if not self.input_has_agent_dim:
            raise ValueError("AttentionModel reads the agents' observation rows (input with the agent "
                             "dimension); the uas_sep task has no global state")
        if not self.is_critic:
            if self.centralised or not self.share_params:
                raise ValueError("the AttentionModel actor is decentralised with shared parameters "
                                 "(share_policy_params=True): the flight slots are interchangeable")
            if outputs != NUM_ACTIONS:
                raise ValueError(f"the actor has {NUM_ACTIONS} logits, the output spec asks for {outputs}")
            actor, _ = make_networks(self.layout, embed_dim, num_heads, hold_bias=hold_bias)
            self.network: nn.Module = actor
        elif not self.centralised:
            self.network = AttentionNetwork(self.layout, outputs, embed_dim, num_heads)
        else:
            self.network = AttentionNetwork(self.layout, embed_dim, embed_dim, num_heads)
            width = 2 * embed_dim if self.output_has_agent_dim else embed_dim
            self.value_head = nn.Sequential(nn.Linear(width, embed_dim), Tanh(), nn.Linear(embed_dim, outputs))
        self.to(self.device)

    def _forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        rows = tensordict.get(self.in_key)
        if rows.shape[-1] != self.layout.size:
            raise ValueError(f"AttentionModel expects rows of {self.layout.size} features, got {rows.shape[-1]}")
        flying = rows[..., self.layout.own_index("speed")] > 0  # empty slots are all-zero rows
        out = ActiveRows(self.network)(rows, flying)
        if self.is_critic and self.centralised:
            out = self._central_values(out, flying)
        tensordict.set(self.out_key, out)
        return tensordict

    def _central_values(self, embedding: torch.Tensor, flying: torch.Tensor) -> torch.Tensor:
        """``(..., N, E)`` embeddings -> ``(..., N, 1)`` per-aircraft values (or ``(..., 1)``)."""
        weight = flying.unsqueeze(-1).to(embedding.dtype)
        mean = (embedding * weight).sum(-2) / weight.sum(-2).clamp(min=1.0)  # (..., E)
        if not self.output_has_agent_dim:
            return self.value_head(mean)
        together = torch.cat([embedding, mean.unsqueeze(-2).expand_as(embedding)], dim=-1)
        return self.value_head(together) * weight


@dataclass
class AttentionModelConfig(ModelConfig):
    """BenchMARL config of :class:`AttentionModel`; :meth:`for_layout` fills the layout fields
    from the env's :class:`~uas_sep_env.layout.ObservationLayout`."""

    embed_dim: int = 64
    num_heads: int = 4
    hold_bias: float = 3.0
    num_intruders: int = 8
    sensing_range_m: float = 750.0
    max_distance_to_goal_m: float = 15_000.0

    supports_vmap = False  # not a field: the model gathers its flying rows (see the masked loss's GAE)

    @staticmethod
    def associated_class() -> type[AttentionModel]:
        return AttentionModel

    @classmethod
    def for_layout(cls, layout: ObservationLayout, **fields: Any) -> AttentionModelConfig:
        """The config for an env whose rows follow ``layout`` (other fields as given)."""
        return cls(num_intruders=layout.num_intruders, sensing_range_m=layout.sensing_range_m,
                   max_distance_to_goal_m=layout.max_distance_to_goal_m, **fields)


def export_attention_policy(experiment: Any, path: str | Path, metadata: dict[str, Any] | None = None) -> Path:
    """Save the experiment's :class:`AttentionModel` actor as a package PPO checkpoint
    (:func:`~uas_sep_env.baselines.ppo.save_checkpoint`: weights only, layout signature,
    digest), which ``PPOPolicy.load``, ``uas-sep evaluate --policy PATH`` and ``uas-sep
    benchmark PATH`` fly like the package's own PPO; ``metadata`` goes to its ``extra``."""
    actors = [m for m in experiment.group_policies[AGENTS].modules()
              if isinstance(m, AttentionModel) and not m.is_critic]
    if len(actors) != 1:
        raise TypeError(f"expected one AttentionModel actor in the experiment, found {len(actors)}")
    network = actors[0].network
    assert isinstance(network, AttentionNetwork)
    return save_checkpoint(path, network, extra=metadata)
