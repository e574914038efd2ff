"""The PPO attention policy: actor/critic networks, the policy wrapper and checkpoint I/O.

Checkpoints are plain dictionaries of tensors, strings and numbers (loadable with
``torch.load(..., weights_only=True)``, so loading never executes code) holding a format
version, the observation layout signature, the network sizes, the weights and a SHA-256
digest of the weights; :func:`load_checkpoint` rejects any file that does not match.
"""

from __future__ import annotations

import hashlib
import io
import math
from collections.abc import Mapping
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
    "MAX_EMBED_DIM",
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
        if self.deterministic:
            return self._most_probable(observation, active)
        with torch.no_grad():
            logits = ActiveRows(self.network)(observation.to(self.network.scale.dtype), active)
        probs = torch.softmax(logits, -1).reshape(-1, NUM_ACTIONS).cpu()
        codes = torch.multinomial(probs, 1, generator=self.generator).reshape(logits.shape[:-1])
        return codes.to(observation.device)

    def _most_probable(self, observation: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
        """The arg-max of :class:`ActiveRows`' logits, ``(..., N)`` codes (an inactive
        aircraft's zero logits give code 0), without its ``(..., N, 3)`` table: the active
        rows are gathered by flat index (``index_select``: the rows of a boolean mask, in its
        order, at a fraction of its cost), each one's arg-max written into zero codes. The
        same network call on the same rows, so the same codes bit for bit (tested)."""
        flat = observation.reshape(-1, observation.shape[-1])
        flying = torch.nonzero(active.reshape(-1)).squeeze(1)
        codes = torch.zeros(flat.shape[0], dtype=torch.long, device=observation.device)
        with torch.no_grad():
            logits = self.network(flat.index_select(0, flying).to(self.network.scale.dtype))
        return codes.index_copy_(0, flying, logits.argmax(-1)).reshape(observation.shape[:-1])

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


def state_digest(state: Mapping[str, torch.Tensor], *extra: torch.Tensor) -> str:
    """SHA-256 hex digest of a state dict (each key, dtype, shape and bytes, keys sorted),
    then the raw bytes of each ``extra`` tensor: what checkpoints store to detect tampering."""
    h = hashlib.sha256()
    for key in sorted(state):
        tensor = state[key].detach().cpu().contiguous()
        h.update(key.encode())
        h.update(str(tensor.dtype).encode())
        h.update(str(tuple(tensor.shape)).encode())
        h.update(tensor.numpy().tobytes())
    for tensor in extra:
        h.update(tensor.detach().cpu().contiguous().numpy().tobytes())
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
    from uas_sep_env.constants import PACKAGE_VERSION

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
        "package_version": PACKAGE_VERSION,
        "layout": layout_signature(actor.layout),
        "layout_max_distance_to_goal_m": float(actor.layout.max_distance_to_goal_m),
        "network": {"embed_dim": actor.embed_dim, "num_heads": actor.num_heads},
        "actor": actor_state,
        "critic": critic_state,
        "digest": state_digest(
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


MAX_EMBED_DIM = 1024
"""Widest network a checkpoint may declare (the shipped policy uses 64). It bounds what a
crafted file can make the loader allocate before its weights are compared with the network:
about 6 M parameters (25 MB) per network at 1024."""

_NUMPY_DTYPES = (torch.float16, torch.float32, torch.float64, torch.int8, torch.int16, torch.int32,
                 torch.int64, torch.uint8, torch.bool)  # what the weights digest can hash


def _shown(value: Any) -> str:
    if isinstance(value, torch.Tensor):
        return f"a tensor of shape {tuple(value.shape)} and dtype {value.dtype}"
    text = repr(value)
    return text if len(text) <= 60 else text[:40] + "..."


class _Payload:
    """Typed access to a loaded checkpoint payload; every problem is a :class:`CheckpointError`."""

    def __init__(self, path: Path, payload: Any) -> None:
        self.path = path
        if not isinstance(payload, dict) or "format" not in payload:
            raise self.error("it is not a uas-sep-env policy checkpoint (no 'format' entry)")
        self.payload = payload

    def error(self, what: str) -> CheckpointError:
        return CheckpointError(f"checkpoint {self.path} was rejected: {what}")

    def entry(self, key: str, where: dict[str, Any] | None = None, name: str | None = None) -> Any:
        where = self.payload if where is None else where
        if key not in where:
            raise self.error(f"it lacks the entry {name or key!r}")
        return where[key]

    def table(self, key: str, where: dict[str, Any] | None = None, name: str | None = None) -> dict[str, Any]:
        value = self.entry(key, where, name)
        if not isinstance(value, dict) or not all(isinstance(k, str) for k in value):
            raise self.error(f"{name or key!r} must be a dictionary with string keys, got {_shown(value)}")
        return value

    def integer(self, value: Any, name: str, low: int, high: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
            raise self.error(f"{name} must be an int in [{low}, {high}], got {_shown(value)}")
        return value

    def number(self, value: Any, name: str, high: float) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not (
                math.isfinite(value) and 0 < value <= high):
            raise self.error(f"{name} must be a number in (0, {high:g}], got {_shown(value)}")
        return float(value)

    def weights(self, key: str) -> dict[str, torch.Tensor]:
        state = self.table(key)
        for name, tensor in state.items():
            where = f"{key}[{name!r}]"
            if not isinstance(tensor, torch.Tensor):
                raise self.error(f"{where} must be a tensor, got {_shown(tensor)}")
            if tensor.layout != torch.strided or tensor.dtype not in _NUMPY_DTYPES or tensor.is_quantized:
                raise self.error(f"{where} must be a dense tensor of a plain dtype, got {tensor.layout} {tensor.dtype}")
            if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
                raise self.error(f"{where} holds NaN or infinite values")
        return state

    def fit(self, network: AttentionNetwork, state: dict[str, torch.Tensor], key: str) -> None:
        """Same names, shapes and dtypes as the network's own state, then load (strict)."""
        own = network.state_dict()
        missing, unexpected = sorted(set(own) - set(state)), sorted(set(state) - set(own))
        if missing or unexpected:
            raise self.error(f"{key} weights do not fit the network: missing {missing[:4]}, unexpected "
                             f"{unexpected[:4]}")
        for name, tensor in own.items():
            if state[name].shape != tensor.shape or state[name].dtype != tensor.dtype:
                raise self.error(f"{key}[{name!r}] has shape {tuple(state[name].shape)} and dtype "
                                 f"{state[name].dtype}; the network needs {tuple(tensor.shape)} and {tensor.dtype}")
        try:
            network.load_state_dict(state)
        except RuntimeError as exc:
            raise self.error(f"{key} weights do not fit the network: {exc}") from exc


def load_checkpoint(
    path: str | Path, layout: ObservationLayout | None = None
) -> tuple[AttentionNetwork, AttentionNetwork | None, dict[str, Any]]:
    """Load a checkpoint written by :func:`save_checkpoint`, weights-only.

    Every entry is checked for its type and range before it is used, so a crafted payload
    (wrong types, missing keys, odd shapes or dtypes, non-finite weights, absurd sizes) is a
    :class:`CheckpointError` naming the entry, never a ``KeyError``/``TypeError`` from deep
    inside. Sizes are bounded before anything is allocated: ``num_intruders <=
    MAX_NUM_INTRUDERS``, ``sensing_range_m <= MAX_SENSING_RANGE_M``, ``embed_dim <=``
    :data:`MAX_EMBED_DIM`.

    Args:
        path: The ``.pt`` file.
        layout: The env's layout; if given, the checkpoint's feature names, slot count and
            sensing range must match it.

    Returns:
        ``(actor, critic or None, extra metadata)``.

    Raises:
        FileNotFoundError: no such file.
        CheckpointError: a directory or device, not a weights-only checkpoint (e.g. a pickle
            with code), corrupt, wrong format version, any malformed entry, weights whose
            digest does not match (tampered), or a layout that differs from ``layout``.
    """
    path = Path(path)
    p = _Payload(path, _read_payload(path))
    actor_state, critic_state = _verified_weights(p)
    train_layout = _checked_layout(p, layout)
    net = p.table("network")
    embed_dim = p.integer(p.entry("embed_dim", net, "network.embed_dim"), "network.embed_dim", 1, MAX_EMBED_DIM)
    num_heads = p.integer(p.entry("num_heads", net, "network.num_heads"), "network.num_heads", 1, embed_dim)
    if embed_dim % num_heads:
        raise p.error(f"network.num_heads={num_heads} does not divide network.embed_dim={embed_dim}")
    actor = AttentionNetwork(train_layout, NUM_ACTIONS, embed_dim, num_heads)
    p.fit(actor, actor_state, "actor")
    critic = None
    if critic_state:
        critic = AttentionNetwork(train_layout, 1, embed_dim, num_heads)
        p.fit(critic, critic_state, "critic")
    extra = dict(p.table("extra")) if "extra" in p.payload else {}
    version_text = p.payload.get("package_version")
    if version_text is not None and not isinstance(version_text, str):
        raise p.error(f"'package_version' must be a string, got {_shown(version_text)}")
    extra["package_version"] = version_text
    return actor, critic, extra


def _read_payload(path: Path) -> Any:
    """The weights-only payload of the regular file ``path`` (see :func:`load_checkpoint`)."""
    if path.is_dir():
        raise CheckpointError(f"checkpoint {path} is a directory, not a .pt file")
    if not path.exists():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} is not a regular file (a device, pipe or socket)")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - unpickling a crafted file can fail in any way
        raise CheckpointError(
            f"checkpoint {path} was rejected: it is not a valid weights-only checkpoint "
            f"(corrupt, tampered with, or holding arbitrary Python objects): {exc}"
        ) from exc


def _verified_weights(p: _Payload) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """``(actor, critic)`` state dicts, after the format version, the required entries and
    the weights digest are checked."""
    version = p.entry("format")
    if isinstance(version, bool) or not isinstance(version, int) or version != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"checkpoint {p.path} has format version {_shown(version)}; this "
            f"package reads version {CHECKPOINT_FORMAT}"
        )
    for key in ("layout", "network", "actor", "critic", "digest", "layout_max_distance_to_goal_m"):
        p.entry(key)
    actor_state, critic_state = p.weights("actor"), p.weights("critic")
    if not actor_state:
        raise p.error("its actor holds no weights")
    digest = p.entry("digest")
    if not isinstance(digest, str):
        raise p.error(f"'digest' must be a string, got {_shown(digest)}")
    if state_digest({**{f"actor.{k}": v for k, v in actor_state.items()},
                     **{f"critic.{k}": v for k, v in critic_state.items()}}) != digest:
        raise CheckpointError(
            f"checkpoint {p.path} was rejected: its weights do not match their "
            "recorded SHA-256 digest (the file was modified)"
        )
    return actor_state, critic_state


def _checked_layout(p: _Payload, layout: ObservationLayout | None) -> ObservationLayout:
    """The layout the checkpoint was trained on, after its entries are bounded and compared
    with ``layout`` (when given) and with what this package provides."""
    from uas_sep_env.config import MAX_NUM_INTRUDERS, MAX_SENSING_RANGE_M
    from uas_sep_env.scenario import MAX_ROUTE_LENGTH_M

    sig = p.table("layout")
    for key in ("own_features", "intruder_features"):
        names = p.entry(key, sig, f"layout.{key}")
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise p.error(f"layout.{key} must be a list of feature names, got {_shown(names)}")
    num_intruders = p.integer(p.entry("num_intruders", sig, "layout.num_intruders"), "layout.num_intruders",
                              1, MAX_NUM_INTRUDERS)
    sensing_range_m = p.number(p.entry("sensing_range_m", sig, "layout.sensing_range_m"),
                               "layout.sensing_range_m", MAX_SENSING_RANGE_M)
    max_to_goal = p.number(p.entry("layout_max_distance_to_goal_m"), "layout_max_distance_to_goal_m",
                           MAX_ROUTE_LENGTH_M)
    if layout is not None and layout_signature(layout) != sig:
        raise CheckpointError(
            f"checkpoint {p.path} was trained on observation layout {sig}, but the env's layout is "
            f"{layout_signature(layout)}; features, slot count and sensing range must match"
        )
    try:
        train_layout = ObservationLayout(num_intruders=num_intruders, sensing_range_m=sensing_range_m,
                                         max_distance_to_goal_m=max_to_goal)
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {p.path} has an invalid layout entry: {exc}") from exc
    if layout_signature(train_layout) != sig:
        raise CheckpointError(
            f"checkpoint {p.path} uses features {sig} that this package version does not provide"
        )
    return train_layout


SHIPPED_CHECKPOINTS: dict[str, str] = {
    "ppo_nominal.pt": "trained on nominal observations (docs/baselines.md, Training runs)",
    "ppo_robust.pt": "trained under R-contamination GNSS degradation (docs/baselines.md, Robust PPO)",
    "ppo_lagrangian.pt": "PPO-Lagrangian under an episode-cost limit, trained under R-contamination "
                         "(docs/safe_rl.md)",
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
