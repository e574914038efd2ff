"""Ray RLlib on the PettingZoo env: a ``MultiAgentEnv`` whose agents are the flights, and the
export of a shared policy's actor as weights-only data.

RLlib's multi-agent API maps each agent id to a policy (``policy_mapping_fn``); with every
aircraft mapped to one module (``"shared"``) the network is shared and each aircraft's
trajectory, reward and episode end are its own. :class:`UASSepMultiAgentEnv` runs the *live*
:func:`uas_sep_env.adapters.pettingzoo.parallel_env`, so an agent's RLlib episode is exactly its
flight: it joins with its first observation when it spawns and is terminated when it arrives
(truncated at the time limit); no zero-row padding enters the batches. It replaces RLlib's
``ParallelPettingZooEnv`` here for two reasons read from RLlib 2.61's code: that wrapper
takes the agents' spaces from ``agents`` after one ``reset`` (in the live env only the
aircraft flying at t = 0), and it ends the episode when *every agent of a step's dict* is
terminated, or every one truncated, which misses a last step where one aircraft arrives as
the time limit cuts the others off. Here the spaces cover every slot and ``"__all__"`` is the
PettingZoo episode end (``agents == []``): terminated when every flight arrived, truncated at
the time limit. ``infos`` are not forwarded (the truth stays in the PettingZoo env).

:func:`export_shared_actor` writes the actor of RLlib's default PPO module (``encoder.
actor_encoder`` MLP, then the ``pi`` head) as :mod:`uas_sep_env.baselines.row_mlp` files, so
the package's evaluator and CLI fly it without Ray; RLlib's own checkpoints
(``algo.save_to_path``) are pickles by default and are never read by this package.

Runs in the RLlib venv: ``bash tools/rllib_venv.sh`` (ray[rllib] 2.61 pins gymnasium 1.2.2).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

try:
    from ray.rllib.env.multi_agent_env import MultiAgentEnv
except ImportError as error:  # pragma: no cover - depends on the installation
    raise ImportError("uas_sep_env.adapters.rllib needs Ray RLlib: bash tools/rllib_venv.sh "
                      "(or pip install 'uas-sep-env[rllib]' where its gymnasium pin fits)") from error

from uas_sep_env.adapters.pettingzoo import parallel_env
from uas_sep_env.baselines.row_mlp import RowMLPPolicy, row_mlp

__all__ = ["UASSepMultiAgentEnv", "export_shared_actor", "SHARED"]

SHARED = "shared"
"""The module id every aircraft maps to in the recipe (``policy_mapping_fn``)."""


class UASSepMultiAgentEnv(MultiAgentEnv):  # type: ignore[misc]
    """RLlib ``MultiAgentEnv`` over the live PettingZoo env (module docstring).

    Args:
        config: Keyword arguments of :func:`uas_sep_env.adapters.pettingzoo.parallel_env` (RLlib's
            ``env_config``: ``stages``, ``scale_observations``, ``scenario``, ...);
            ``fixed_agents`` is refused (an agent's episode is its flight).
    """

    def __init__(self, config: dict[str, Any] | None = None) -> None:
        super().__init__()
        config = dict(config or {})
        if config.pop("fixed_agents", False):
            raise ValueError("UASSepMultiAgentEnv runs the live PettingZoo env; fixed_agents=True is not supported")
        self.par_env = parallel_env(**config)
        self.possible_agents = list(self.par_env.possible_agents)
        self.agents: list[str] = []
        self.observation_spaces = {a: self.par_env.observation_space(a) for a in self.possible_agents}
        self.action_spaces = {a: self.par_env.action_space(a) for a in self.possible_agents}

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
        observations, _ = self.par_env.reset(seed=seed, options=options)
        self.agents = list(self.par_env.agents)
        return observations, {}

    def step(self, action_dict: dict[str, Any]) -> tuple[dict[str, Any], dict[str, float], dict[str, bool],
                                                         dict[str, bool], dict[str, Any]]:
        observations, rewards, terminations, truncations, _ = self.par_env.step(action_dict)
        over = not self.par_env.agents
        cut = over and any(truncations.values())
        terminations["__all__"], truncations["__all__"] = over and not cut, cut
        self.agents = list(self.par_env.agents)
        return observations, rewards, terminations, truncations, {}

    def render(self) -> Any:
        return self.par_env.render()

    def close(self) -> None:
        self.par_env.close()


def _linears(state: dict[str, torch.Tensor], prefix: str) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """``(weight, bias)`` of the Linear layers under ``prefix`` (``<prefix><i>.weight``), in order."""
    keys = [k for k in state if k.startswith(prefix) and k.endswith(".weight")]
    keys.sort(key=lambda k: int(k[len(prefix):].split(".")[0]))
    return [(state[k], state[k[:-len("weight")] + "bias"]) for k in keys]


def export_shared_actor(module: Any, path: str | Path, *, activation: str = "tanh", scale: Any = None,
                        source: dict[str, Any] | None = None) -> tuple[Path, Path]:
    """Write the actor of RLlib's default PPO torch module (the Linear layers of
    ``encoder.actor_encoder.net.mlp`` -- ``encoder.encoder`` with ``vf_share_layers`` -- then
    ``pi.net.mlp``) as ``<path>.pt`` + ``<path>.json``
    (:meth:`RowMLPPolicy.save`); ``activation`` is the model config's ``fcnet_activation``,
    ``scale`` what the training rows were divided by.

    Raises:
        ValueError: the module's actor is not an MLP of that form.
    """
    state = {k: v.detach().cpu() for k, v in module.state_dict().items()}
    body = _linears(state, "encoder.actor_encoder.net.mlp.") or _linears(state, "encoder.encoder.net.mlp.")
    layers = body + _linears(state, "pi.net.mlp.")
    if len(layers) < 2 or layers[-1][0].shape[0] != 3:
        raise ValueError(f"expected RLlib's default PPO MLP actor ending in 3 logits, got {sorted(state)}")
    hidden = [int(w.shape[0]) for w, _ in layers[:-1]]
    network = row_mlp(int(layers[0][0].shape[1]), hidden, activation)
    with torch.no_grad():
        for layer, (w, b) in zip([m for m in network if isinstance(m, torch.nn.Linear)], layers, strict=True):
            layer.weight.copy_(w)
            layer.bias.copy_(b)
    return RowMLPPolicy.save(path, network, hidden=hidden, activation=activation, scale=scale,
                             source={"library": "ray[rllib]", **(source or {})})
