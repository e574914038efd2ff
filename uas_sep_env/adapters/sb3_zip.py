"""Stable-Baselines3 ``.zip`` models read as data: no code runs at load.

An SB3 ``.zip`` is a pickle container: beside ``policy.pth`` (a state dict) its ``data`` JSON
holds ``:serialized:`` entries -- base64 cloudpickles of the spaces, the policy class, the
schedules -- that ``PPO.load`` unpickles, so a crafted file runs code when loaded. This
module never does: it reads ``policy.pth`` with ``torch.load(..., weights_only=True)`` (from
the archive, in memory), reads only the *plain* JSON fields of ``data`` (never a
``:serialized:`` payload), and rebuilds the actor network from a plain description:

* the package's own saves (:func:`save_model`) carry ``uas_sep_env.json`` inside the zip
  (network, activation, observation kind, frame and scale: everything needed to act);
* a ``<model>.json`` beside the zip (``examples/sb3_ppo.py``'s ``observation_scale``) is read
  for the joint models of :func:`uas_sep_env.adapters.sb3.make_vec_env`;
* otherwise (a zip saved by SB3 alone) the layer sizes come from the state dict's shapes and
  the activation from the plain ``policy_kwargs`` field: ``{}`` states SB3's default
  (``Tanh`` for PPO / A2C actor-critics, ``ReLU`` for DQN), a plain ``activation_fn`` string
  names another; anything else (a custom feature extractor, an unknown activation) is
  refused.

Networks rebuilt: SB3's ``ActorCriticPolicy`` family (PPO, A2C, sb3-contrib's MaskablePPO;
``MlpPolicy`` on the per-aircraft ``Box(F)`` of :mod:`uas_sep_env.adapters.sb3_agents`, or
``MultiInputPolicy`` on the joint ``{"active", "observation"}`` Dict) and DQN's ``QNetwork``
(per-aircraft). Anything that would need unpickling raises ``ValueError`` saying so, unless
``trust_pickle=True`` (``--trust-pickle`` on the CLI) hands the file to SB3's own loader.
Malformed, empty and foreign archives raise ``ValueError`` with one line.
"""

from __future__ import annotations

import io
import json
import pickle
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

DESCRIPTION_ENTRY = "uas_sep_env.json"
"""The archive entry :func:`save_model` writes."""

MAX_ENTRY_BYTES = 256 * 2**20
"""Largest ``policy.pth`` / ``data`` entry read (a guard against archive bombs)."""

ACTIVATIONS: dict[str, type[nn.Module]] = {
    "tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU, "leaky_relu": nn.LeakyReLU, "silu": nn.SiLU,
    "gelu": nn.GELU, "sigmoid": nn.Sigmoid,
}
"""Activation names of a description (each with torch's default arguments)."""

_CLASS_NAMES = {cls.__name__: name for name, cls in ACTIVATIONS.items()}
_NETWORK_KWARGS = {"net_arch", "activation_fn"}  # policy_kwargs that shape the actor network
_HARMLESS_KWARGS = {"ortho_init", "optimizer_class", "optimizer_kwargs", "log_std_init", "normalize_images",
                    "share_features_extractor"}  # training-only, or no parameters for flat inputs

__all__ = ["SB3Archive", "ActorNetwork", "read_archive", "build_actor", "save_model", "ACTIVATIONS",
           "DESCRIPTION_ENTRY"]


@dataclass(frozen=True)
class SB3Archive:
    """What a ``.zip`` holds that can be read without code.

    Attributes:
        state_dict: ``policy.pth``'s tensors.
        plain: ``data``'s fields that are plain JSON (``:serialized:`` entries keep only
            their plain siblings, under the same key; their payload is dropped unread).
        description: ``uas_sep_env.json`` if the archive has it, else ``None``.
    """

    state_dict: dict[str, torch.Tensor]
    plain: dict[str, Any]
    description: dict[str, Any] | None


def _refuse(path: Path, why: str) -> ValueError:
    return ValueError(f"{path}: {why}")


def _read_entry(archive: zipfile.ZipFile, name: str, path: Path) -> bytes:
    try:
        info = archive.getinfo(name)
    except KeyError:
        raise _refuse(path, f"not a Stable-Baselines3 model (no {name!r} entry in the zip)") from None
    if info.file_size > MAX_ENTRY_BYTES:
        raise _refuse(path, f"entry {name!r} is {info.file_size} bytes (at most {MAX_ENTRY_BYTES} read)")
    try:
        return archive.read(name)
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as error:
        raise _refuse(path, f"entry {name!r} cannot be read ({error})") from None


def _plain_fields(data: Any, path: Path) -> dict[str, Any]:
    if not isinstance(data, dict):
        raise _refuse(path, "its 'data' entry is not a JSON object")
    out: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, dict) and ":serialized:" in value:
            out[key] = {k: v for k, v in value.items() if k != ":serialized:"}
            out[key][":pickled:"] = True
        else:
            out[key] = value
    return out


def read_archive(path: str | Path) -> SB3Archive:
    """Read a ``.zip``'s tensors and plain fields (module docstring); nothing is unpickled.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a zip, empty, no ``policy.pth`` / ``data``, a ``policy.pth`` that is not
            a weights-only state dict, or a ``data`` / description that is not JSON.
    """
    file = Path(path)
    if not file.is_file():
        raise FileNotFoundError(f"Stable-Baselines3 model not found: {file}")
    try:
        archive = zipfile.ZipFile(file)
    except (zipfile.BadZipFile, OSError, EOFError) as error:
        raise _refuse(file, f"not a zip archive ({error})") from None
    with archive:
        if not archive.namelist():
            raise _refuse(file, "an empty zip archive, not a Stable-Baselines3 model")
        weights = _read_entry(archive, "policy.pth", file)
        try:
            data = json.loads(_read_entry(archive, "data", file).decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as error:
            raise _refuse(file, f"its 'data' entry is not JSON ({error})") from None
        description = None
        if DESCRIPTION_ENTRY in archive.namelist():
            try:
                description = json.loads(_read_entry(archive, DESCRIPTION_ENTRY, file).decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError) as error:
                raise _refuse(file, f"its {DESCRIPTION_ENTRY!r} entry is not JSON ({error})") from None
            if not isinstance(description, dict):
                raise _refuse(file, f"its {DESCRIPTION_ENTRY!r} entry is not a JSON object")
    try:
        state = torch.load(io.BytesIO(weights), map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, OSError, zipfile.BadZipFile) as error:
        first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise _refuse(file, f"its policy.pth is not a weights-only state dict (refused, nothing unpickled: "
                            f"{first})") from None
    if not isinstance(state, dict) or not all(isinstance(k, str) and isinstance(v, torch.Tensor)
                                              for k, v in state.items()):
        raise _refuse(file, "its policy.pth is not a state dict of named tensors")
    return SB3Archive(state, _plain_fields(data, file), description)


class ActorNetwork(nn.Module):
    """SB3's acting path as plain torch: ``hidden`` Linear + activation layers, then a Linear
    to the action logits (or Q-values). Input ``(..., in_features)``, output ``(..., out)``."""

    def __init__(self, sizes: list[int], activation: str, out_features: int) -> None:
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
        layers: list[nn.Module] = []
        for a, b in zip(sizes[:-1], sizes[1:], strict=True):
            layers += [nn.Linear(a, b), ACTIVATIONS[activation]()]
        self.hidden = nn.Sequential(*layers)
        self.head = nn.Linear(sizes[-1], out_features)
        self.sizes, self.activation = list(sizes), activation

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.hidden(x))


def _linear_chain(state: dict[str, torch.Tensor], prefix: str, path: Path) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """The ``prefix.{0,2,4,...}.weight/bias`` Linear layers of an SB3 ``nn.Sequential``."""
    pattern = re.compile(re.escape(prefix) + r"\.(\d+)\.(weight|bias)$")
    found: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in state.items():
        match = pattern.match(key)
        if match:
            found.setdefault(int(match.group(1)), {})[match.group(2)] = value
    indices = sorted(found)
    if indices != list(range(0, 2 * len(indices), 2)) or any(set(v) != {"weight", "bias"} for v in found.values()):
        raise _refuse(path, f"its {prefix} layers are not an SB3 MLP (Linear at 0, 2, 4, ...): {indices}")
    return [(found[i]["weight"], found[i]["bias"]) for i in indices]


def _activation(archive: SB3Archive, default: str, path: Path) -> str:
    kwargs = archive.plain.get("policy_kwargs", {})
    if not isinstance(kwargs, dict):
        raise _refuse(path, "its policy_kwargs field is not a JSON object")
    named = {k for k in kwargs if not k.startswith(":")}
    unknown = named - _NETWORK_KWARGS - _HARMLESS_KWARGS - {"__module__"}
    if unknown:
        raise _refuse(path, f"its policy_kwargs {sorted(unknown)} describe a network this loader cannot "
                            "rebuild without unpickling (pass trust_pickle=True / --trust-pickle to use SB3's "
                            "loader, which runs the file's pickles)")
    text = kwargs.get("activation_fn")
    if text is None:
        return default
    match = re.fullmatch(r"<class 'torch\.nn\.modules\.activation\.(\w+)'>", str(text))
    if match is None or match.group(1) not in _CLASS_NAMES:
        raise _refuse(path, f"its activation {text!r} is not one this loader rebuilds "
                            f"({sorted(_CLASS_NAMES)}); pass trust_pickle=True / --trust-pickle for SB3's loader")
    return _CLASS_NAMES[match.group(1)]


def build_actor(archive: SB3Archive, path: str | Path = "model.zip") -> tuple[ActorNetwork, str]:
    """The actor network of an archive and its family (``"actor_critic"`` or ``"dqn"``).

    Raises:
        ValueError: a state dict of another structure (a custom extractor, a CNN, SAC, ...),
            layer shapes that do not chain, or a description naming an unknown activation.
    """
    file = Path(path)
    state = archive.state_dict
    keys = set(state)
    if any(k.startswith("q_net.q_net.") for k in keys):
        family, prefix, head = "dqn", "q_net.q_net", None
        default = "relu"
        allowed = ("q_net.", "q_net_target.")
    elif {"action_net.weight", "action_net.bias"} <= keys:
        family, prefix, head = "actor_critic", "mlp_extractor.policy_net", "action_net"
        default = "tanh"
        allowed = ("mlp_extractor.policy_net.", "mlp_extractor.value_net.", "action_net.", "value_net.")
    else:
        raise _refuse(file, "its policy.pth is not an SB3 actor-critic (PPO, A2C, MaskablePPO) or DQN network "
                            "this loader rebuilds")
    strays = sorted(k for k in keys if not k.startswith(allowed))
    if strays:
        raise _refuse(file, f"its network has parameters this loader cannot rebuild ({strays[:3]}, e.g. a custom "
                            "feature extractor); pass trust_pickle=True / --trust-pickle for SB3's loader")
    layers = _linear_chain(state, prefix, file)
    if head is not None:
        layers.append((state[f"{head}.weight"], state[f"{head}.bias"]))
    if not layers:
        raise _refuse(file, "its network has no layers")
    described = (archive.description or {}).get("activation")
    activation = str(described) if described is not None else _activation(archive, default, file)
    sizes = [int(layers[0][0].shape[1])]
    for weight, bias in layers:
        if weight.ndim != 2 or bias.shape != (weight.shape[0],) or weight.shape[1] != sizes[-1]:
            raise _refuse(file, f"its layer shapes do not chain ({tuple(weight.shape)} after {sizes})")
        sizes.append(int(weight.shape[0]))
    net = ActorNetwork(sizes[:-1], activation, sizes[-1])
    params = [p for pair in layers for p in pair]
    with torch.no_grad():
        for target, source in zip(net.parameters(), params, strict=True):
            target.copy_(source.to(torch.float32))
    net.eval()
    return net, family


def save_model(model: Any, path: str | Path, env: Any = None, training: dict[str, Any] | None = None) -> Path:
    """``model.save(path)`` plus a plain ``uas_sep_env.json`` entry (network, activation,
    observation kind, frame, scale) so the ``.zip`` loads without unpickling anything.

    Args:
        model: An SB3 PPO / A2C / DQN (or MaskablePPO) model with an ``MlpPolicy``.
        path: Where to write (``.zip`` added when missing, as SB3 does).
        env: The env it trained on (default ``model.get_env()``); an
            :class:`~uas_sep_env.adapters.sb3_agents.AgentVecEnv` (or a VecEnv wrapper of one) gives
            its frame and scale.
        training: A plain JSON record of the run (budget, hyper-parameters, ...), stored
            under ``"training"`` in the description.

    Raises:
        TypeError: ``env`` is not (a wrapper of) an ``AgentVecEnv``, or the policy's activation is not
            one of :data:`ACTIVATIONS`.
    """
    from uas_sep_env.adapters.sb3_agents import AgentVecEnv

    env = model.get_env() if env is None else env
    base = env
    while not isinstance(base, AgentVecEnv) and hasattr(base, "venv"):
        base = base.venv
    if not isinstance(base, AgentVecEnv):
        raise TypeError(f"env must be an AgentVecEnv (make_agent_vec_env) or a VecEnv wrapper of one, "
                        f"got {type(env).__name__}")
    if base is not env:
        raise TypeError("save_model saves models trained on the AgentVecEnv itself: a VecEnv wrapper "
                        f"({type(env).__name__}) changes the observations and is not saved with the model")
    activation_fn = getattr(model.policy, "activation_fn", None)
    if activation_fn is None and hasattr(model.policy, "q_net"):
        activation_fn = model.policy.q_net.activation_fn
    name = _CLASS_NAMES.get(getattr(activation_fn, "__name__", ""))
    if name is None:
        raise TypeError(f"the policy's activation {activation_fn!r} is not one of {sorted(_CLASS_NAMES.values())}")
    description = {**base.description(), "activation": name, "algorithm": type(model).__name__}
    if training is not None:
        description["training"] = json.loads(json.dumps(training))  # plain JSON or TypeError
    file = Path(path)
    file = file if file.suffix == ".zip" else file.with_name(file.name + ".zip")
    model.save(str(file))
    with zipfile.ZipFile(file, "a") as archive:
        archive.writestr(DESCRIPTION_ENTRY, json.dumps(description, indent=2) + "\n")
    return file
