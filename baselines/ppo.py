"""The PPO attention policy: actor/critic networks, the policy wrapper and checkpoint I/O.

Checkpoints are plain dictionaries of tensors, strings and numbers (loadable with
``torch.load(..., weights_only=True)``, so loading never executes code) holding a format
version, the observation layout signature, the network sizes, the weights and a SHA-256
digest of the weights; :func:`load_checkpoint` rejects any file that does not match.
"""

from __future__ import annotations

import hashlib
import io
import pickle
from importlib import resources
from pathlib import Path
from typing import Any

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from uas_sep_env.baselines.network import ActiveRows, AttentionNetwork
from uas_sep_env.baselines.policies import Policy

from uas_sep_env.constants import NUM_ACTIONS
from uas_sep_env.keys import ACTION_KEY, OBSERVATION_KEY
from uas_sep_env.layout import ObservationLayout

__all__ = [
    "PPOPolicy",
    "make_networks",
    "save_checkpoint",
    "load_checkpoint",
    "layout_signature",
    "shipped_checkpoint_path",
    "load_shipped_policy",
    "SHIPPED_CHECKPOINTS",
    "CHECKPOINT_FORMAT",
    "CheckpointError",
]

CHECKPOINT_FORMAT = 1
"""Version of the checkpoint dictionary layout; bumped on incompatible changes."""

SHIPPED_CHECKPOINT = "ppo_nominal.pt"


class CheckpointError(ValueError):
    """A checkpoint file is unreadable, tampered with, or does not match this package/env."""


def layout_signature(layout: ObservationLayout) -> dict[str, Any]:
    """What a checkpoint must agree on with the env: feature names, order and slot count."""
    return {
        "own_features": [f.name for f in layout.own_features],
        "intruder_features": [f.name for f in layout.intruder_features],
        "num_intruders": int(layout.num_intruders),
        "sensing_range_m": float(layout.sensing_range_m),
    }


def make_networks(
    layout: ObservationLayout, embed_dim: int = 64, num_heads: int = 4, hold_bias: float = 3.0
) -> tuple[AttentionNetwork, AttentionNetwork]:
    """A fresh actor (3 logits) and critic (1 value) pair; the actor's last layer starts
    small with a bias towards *hold*, so an untrained policy mostly flies straight."""
    actor = AttentionNetwork(layout, NUM_ACTIONS, embed_dim, num_heads)
    critic = AttentionNetwork(layout, 1, embed_dim, num_heads)
    last = actor.head[-1]
    assert isinstance(last, nn.Linear)
    with torch.no_grad():
        last.weight.mul_(0.01)
        last.bias.copy_(torch.tensor([0.0, float(hold_bias), 0.0]))
    return actor, critic


class PPOPolicy(Policy):
    """The trained attention policy, shared by every aircraft.

    Callable like every :class:`~uas_sep_env.baselines.Policy` (Gymnasium dict / NumPy
    array -> codes; TensorDict -> TensorDict with ``("agents", "action")``) and
    :meth:`as_module` gives a TorchRL module on ``("agents", "observation")``.

    Args:
        actor: An :class:`AttentionNetwork` with 3 outputs (logits).
        critic: Optional value network (kept for checkpoints and further training).
        deterministic: Take the most probable action (default) or sample.
        seed: Seed of the policy's own generator for sampled actions.
    """

    name = "ppo"

    def __init__(
        self,
        actor: AttentionNetwork,
        critic: AttentionNetwork | None = None,
        deterministic: bool = True,
        seed: int = 0,
        metadata: dict[str, Any] | None = None,
    ) -> None:
        if not isinstance(actor, AttentionNetwork) or actor.out_features != NUM_ACTIONS:
            raise TypeError("actor must be an AttentionNetwork with 3 outputs")
        super().__init__(actor.layout)
        self.network = actor.eval()
        self.critic = critic.eval() if critic is not None else None
        self.deterministic = bool(deterministic)
        self.seed = seed
        self.generator = torch.Generator().manual_seed(seed)
        self.metadata = dict(metadata or {})

    def reset(self, seed: int | None = None) -> None:
        self.generator.manual_seed(self.seed if seed is None else int(seed))

    def logits(self, observation: torch.Tensor) -> torch.Tensor:
        """``(..., N, F)`` -> ``(..., N, 3)`` action logits."""
        return self.network(observation)

    def act(self, observation: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            logits = ActiveRows(self.network)(observation.to(self.network.scale.dtype), active)
        if self.deterministic:
            return logits.argmax(-1)
        probs = torch.softmax(logits, -1).reshape(-1, NUM_ACTIONS).cpu()
        codes = torch.multinomial(probs, 1, generator=self.generator).reshape(logits.shape[:-1])
        return codes.to(observation.device)

    def as_module(self) -> TensorDictModule:
        """TorchRL module ``("agents", "observation") -> ("agents", "action")`` (same weights)."""
        return TensorDictModule(_PolicyModule(self), in_keys=[OBSERVATION_KEY], out_keys=[ACTION_KEY])

    def save(self, path: str | Path, extra: dict[str, Any] | None = None) -> Path:
        """Write a weights-only checkpoint (see :func:`save_checkpoint`)."""
        return save_checkpoint(path, self.network, self.critic, extra=extra)

    @classmethod
    def load(
        cls,
        path: str | Path,
        layout: ObservationLayout | None = None,
        deterministic: bool = True,
        seed: int = 0,
    ) -> PPOPolicy:
        """Load a checkpoint; a ``layout`` that does not match raises :class:`CheckpointError`."""
        actor, critic, meta = load_checkpoint(path, layout)
        return cls(actor, critic, deterministic=deterministic, seed=seed, metadata=meta)


class _PolicyModule(nn.Module):
    def __init__(self, policy: PPOPolicy) -> None:
        super().__init__()
        self.policy = policy
        self.network = policy.network

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        active = torch.ones(observation.shape[:-1], dtype=torch.bool, device=observation.device)
        return self.policy.act(observation, active)


def _digest(state: dict[str, torch.Tensor]) -> str:
    h = hashlib.sha256()
    for key in sorted(state):
        tensor = state[key].detach().cpu().contiguous()
        h.update(key.encode())
        h.update(str(tensor.dtype).encode())
        h.update(str(tuple(tensor.shape)).encode())
        h.update(tensor.numpy().tobytes())
    return h.hexdigest()


def save_checkpoint(
    path: str | Path,
    actor: AttentionNetwork,
    critic: AttentionNetwork | None = None,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Save actor (and critic) weights with the layout signature and a weights digest.

    Args:
        path: Destination ``.pt`` file (parent folders are created).
        extra: Plain JSON-like metadata (str/int/float/bool/lists/dicts) stored alongside.
    """
    from uas_sep_env import __version__

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    actor_state = {k: v.detach().cpu().clone() for k, v in actor.state_dict().items()}
    critic_state = (
        {k: v.detach().cpu().clone() for k, v in critic.state_dict().items()}
        if critic is not None
        else {}
    )
    payload = {
        "format": CHECKPOINT_FORMAT,
        "package_version": __version__,
        "layout": layout_signature(actor.layout),
        "layout_max_distance_to_goal_m": float(actor.layout.max_distance_to_goal_m),
        "network": {"embed_dim": actor.embed_dim, "num_heads": actor.num_heads},
        "actor": actor_state,
        "critic": critic_state,
        "digest": _digest(
            {
                **{f"actor.{k}": v for k, v in actor_state.items()},
                **{f"critic.{k}": v for k, v in critic_state.items()},
            }
        ),
        "extra": extra or {},
    }
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    path.write_bytes(buffer.getvalue())
    return path


def load_checkpoint(
    path: str | Path, layout: ObservationLayout | None = None
) -> tuple[AttentionNetwork, AttentionNetwork | None, dict[str, Any]]:
    """Load a checkpoint written by :func:`save_checkpoint`, weights-only.

    Args:
        path: The ``.pt`` file.
        layout: The env's layout; if given, the checkpoint's feature names, slot count and
            sensing range must match it.

    Returns:
        ``(actor, critic or None, extra metadata)``.

    Raises:
        FileNotFoundError: no such file.
        CheckpointError: not a weights-only checkpoint (e.g. a pickle with code), corrupt,
            wrong format version, weights whose digest does not match (tampered), or a
            layout that differs from ``layout``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, AttributeError) as exc:
        raise CheckpointError(
            f"checkpoint {path} was rejected: it is not a valid weights-only checkpoint "
            f"(corrupt, tampered with, or holding arbitrary Python objects): {exc}"
        ) from exc
    if not isinstance(payload, dict) or "format" not in payload:
        raise CheckpointError(f"checkpoint {path} is not a uas-sep-env policy checkpoint")
    if payload["format"] != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"checkpoint {path} has format version {payload['format']!r}; this "
            f"package reads version {CHECKPOINT_FORMAT}"
        )
    needed = {"layout", "network", "actor", "critic", "digest", "layout_max_distance_to_goal_m"}
    if not needed <= set(payload):
        raise CheckpointError(f"checkpoint {path} lacks entries {sorted(needed - set(payload))}")
    actor_state, critic_state = payload["actor"], payload["critic"]
    digest = _digest(
        {
            **{f"actor.{k}": v for k, v in actor_state.items()},
            **{f"critic.{k}": v for k, v in critic_state.items()},
        }
    )
    if digest != payload["digest"]:
        raise CheckpointError(
            f"checkpoint {path} was rejected: its weights do not match their "
            "recorded SHA-256 digest (the file was modified)"
        )
    sig = payload["layout"]
    if layout is not None and layout_signature(layout) != sig:
        raise CheckpointError(
            f"checkpoint {path} was trained on observation layout {sig}, but the env's layout is "
            f"{layout_signature(layout)}; features, slot count and sensing range must match"
        )
    try:
        train_layout = ObservationLayout(
            num_intruders=int(sig["num_intruders"]),
            sensing_range_m=float(sig["sensing_range_m"]),
            max_distance_to_goal_m=float(payload["layout_max_distance_to_goal_m"]),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {path} has an invalid layout entry: {exc}") from exc
    if layout_signature(train_layout) != sig:
        raise CheckpointError(
            f"checkpoint {path} uses features {sig} that this package version does not provide"
        )
    net = payload["network"]
    actor = AttentionNetwork(
        train_layout, NUM_ACTIONS, int(net["embed_dim"]), int(net["num_heads"])
    )
    try:
        actor.load_state_dict(actor_state)
        critic = None
        if critic_state:
            critic = AttentionNetwork(train_layout, 1, int(net["embed_dim"]), int(net["num_heads"]))
            critic.load_state_dict(critic_state)
    except RuntimeError as exc:
        raise CheckpointError(f"checkpoint {path} weights do not fit the network: {exc}") from exc
    extra = dict(payload.get("extra", {}))
    extra["package_version"] = payload.get("package_version")
    return actor, critic, extra


SHIPPED_CHECKPOINTS: dict[str, str] = {
    "ppo_nominal.pt": "trained on nominal observations (docs/baselines.md, Training runs)",
    "ppo_robust.pt": "trained under R-contamination GNSS degradation (docs/baselines.md, Robust PPO)",
}
"""The registry of checkpoints shipped in ``uas_sep_env/checkpoints``: file name -> what it
is. Each has a metadata file of the same stem (``.json``: lineage, config, evaluation, digest)."""


def shipped_checkpoint_path(name: str = SHIPPED_CHECKPOINT) -> Path:
    """Path of a PPO checkpoint shipped in ``uas_sep_env/checkpoints``.

    Args:
        name: A key of :data:`SHIPPED_CHECKPOINTS` (default the nominal policy,
            ``"ppo_nominal.pt"``).

    Raises:
        ValueError: ``name`` is not a shipped checkpoint (the path of a registered one is
            returned even if this installation lacks the file; loading it then raises
            ``FileNotFoundError``).
    """
    if name not in SHIPPED_CHECKPOINTS:
        raise ValueError(
            f"unknown shipped checkpoint {name!r}; choose one of {sorted(SHIPPED_CHECKPOINTS)}"
        )
    return Path(str(resources.files("uas_sep_env.checkpoints").joinpath(name)))


def load_shipped_policy(
    layout: ObservationLayout | None = None,
    deterministic: bool = True,
    seed: int = 0,
    name: str = SHIPPED_CHECKPOINT,
) -> PPOPolicy:
    """A shipped PPO policy by name (default the nominal one, trained by ``uas-sep train``;
    ``name="ppo_robust.pt"`` the one trained under degradation; see docs/baselines.md)."""
    return PPOPolicy.load(
        shipped_checkpoint_path(name), layout=layout, deterministic=deterministic, seed=seed
    )
