"""A per-aircraft MLP shared by every aircraft (parameter sharing), as data and as a policy.

What SuperSuit + SB3 (``examples/supersuit_ppo.py``) and RLlib (``examples/rllib_ppo.py``)
train is one network from an aircraft's observation row to the logits of its three codes.
Both export its actor as a *weights-only* file pair, so the package's evaluator and CLI can
fly it without the training library and without unpickling anything:

* ``<path>.pt`` -- a flat ``{name: tensor}`` state dict of :func:`row_mlp` (``torch.save``;
  read back with ``torch.load(..., weights_only=True)``);
* ``<path>.json`` -- the plain fields that rebuild it: ``in_features``, ``hidden``,
  ``activation`` (``"tanh"`` or ``"relu"``), ``observation_scale`` (the ``(F,)`` scale rows
  were divided by in training, or ``null``) and free-form ``source`` notes.

:class:`RowMLPPolicy` flies it: each row, divided by the scale, through the network; the
arg-max code (or a sample from the policy's own generator); slots not flying hold.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from uas_sep_env.baselines.policies import HOLD, Policy

from uas_sep_env.constants import NUM_ACTIONS
from uas_sep_env.layout import ObservationLayout

__all__ = ["row_mlp", "RowMLPPolicy"]

ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU}


def row_mlp(in_features: int, hidden: tuple[int, ...] | list[int], activation: str = "tanh") -> nn.Sequential:
    """``Linear -> act -> ... -> Linear(3)``: rows ``(..., in_features)`` to code logits ``(..., 3)``;
    its state dict names are ``"0.weight"``, ``"0.bias"``, ``"2.weight"``, ... (every other
    index an activation)."""
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
    sizes = [int(in_features), *[int(h) for h in hidden]]
    if any(s < 1 for s in sizes):
        raise ValueError(f"in_features and hidden sizes must be >= 1, got {sizes}")
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        layers += [nn.Linear(a, b), ACTIVATIONS[activation]()]
    layers.append(nn.Linear(sizes[-1], NUM_ACTIONS))
    return nn.Sequential(*layers)


class RowMLPPolicy(Policy):
    """A shared per-aircraft network as a package policy (module docstring).

    Args:
        network: Rows ``(..., F)`` (already divided by ``scale``) -> logits ``(..., 3)``.
        scale: ``(F,)`` per-column scale the training rows were divided by, or ``None``.
        layout: The layout of the env it flies in (checks the row width), or ``None``.
        deterministic: Arg-max codes (default) or samples from the policy's own generator.
        seed: Seed of that generator (:meth:`reset` reseeds it).
    """

    name = "row-mlp"

    def __init__(self, network: nn.Module, scale: Any = None, layout: ObservationLayout | None = None,
                 deterministic: bool = True, seed: int = 0) -> None:
        super().__init__(layout)
        if not isinstance(network, nn.Module):
            raise TypeError(f"network must be a torch.nn.Module, got {type(network).__name__}")
        self.network = network.eval()
        self.scale = None if scale is None else torch.as_tensor(np.asarray(scale, dtype=np.float32))
        if self.scale is not None and (self.scale.ndim != 1 or not bool((self.scale > 0).all())):
            raise ValueError(f"scale must be a 1-D array of positive numbers, got shape {tuple(self.scale.shape)}")
        if layout is not None and self.scale is not None and self.scale.shape[0] != layout.size:
            raise ValueError(f"scale has {self.scale.shape[0]} columns, the layout {layout.size}")
        self.deterministic = bool(deterministic)
        self.seed = int(seed)
        self.generator = torch.Generator().manual_seed(self.seed)

    def reset(self, seed: int | None = None) -> None:
        self.generator.manual_seed(self.seed if seed is None else int(seed))

    def act(self, observation: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
        rows = observation.float() if self.scale is None else observation.float() / self.scale.to(observation.device)
        logits = self.network(rows)
        if self.deterministic:
            codes = logits.argmax(-1)
        else:
            probabilities = torch.softmax(logits.reshape(-1, NUM_ACTIONS).double(), -1).cpu()
            codes = torch.multinomial(probabilities, 1, generator=self.generator).reshape(logits.shape[:-1])
        return torch.where(active, codes.to(observation.device), torch.full_like(codes, HOLD))

    # ------------------------------------------------------------------ files
    @staticmethod
    def save(path: str | Path, network: nn.Sequential, *, hidden: tuple[int, ...] | list[int], activation: str,
             scale: Any = None, source: dict[str, Any] | None = None) -> tuple[Path, Path]:
        """Write ``<path>.pt`` (tensors) and ``<path>.json`` (plain fields) for ``network``, a
        :func:`row_mlp`; returns both paths."""
        base = Path(path).with_suffix("")
        first = next(iter(network.parameters()))
        fields = {"in_features": int(first.shape[1]), "hidden": [int(h) for h in hidden], "activation": activation,
                  "observation_scale": None if scale is None else np.asarray(scale, dtype=np.float32).tolist(),
                  "source": source or {}}
        row_mlp(fields["in_features"], fields["hidden"], activation).load_state_dict(network.state_dict())  # checks
        base.parent.mkdir(parents=True, exist_ok=True)
        torch.save({k: v.detach().cpu().clone() for k, v in network.state_dict().items()}, base.with_suffix(".pt"))
        base.with_suffix(".json").write_text(json.dumps(fields, indent=2) + "\n")
        return base.with_suffix(".pt"), base.with_suffix(".json")

    @classmethod
    def load(cls, path: str | Path, layout: ObservationLayout | None = None, deterministic: bool = True,
             seed: int = 0) -> RowMLPPolicy:
        """Rebuild the policy from ``<path>.pt`` + ``<path>.json`` (nothing unpickled)."""
        base = Path(path).with_suffix("")
        for file in (base.with_suffix(".pt"), base.with_suffix(".json")):
            if not file.is_file():
                raise FileNotFoundError(f"exported row MLP file not found: {file}")
        fields = json.loads(base.with_suffix(".json").read_text())
        network = row_mlp(fields["in_features"], fields["hidden"], fields.get("activation", "tanh"))
        network.load_state_dict(torch.load(base.with_suffix(".pt"), map_location="cpu", weights_only=True))
        return cls(network, fields.get("observation_scale"), layout, deterministic, seed)
