"""A Stable-Baselines3 ``.zip`` as a package policy, loaded without unpickling
(:mod:`uas_sep_env.adapters.sb3_zip`), for ``uas-sep evaluate`` / ``benchmark`` / ``render`` and
:func:`uas_sep_env.apps.evaluation.evaluate`.

:func:`load_sb3_policy` gives an :class:`SB3ActorPolicy`, one batched forward per call:

* **per-aircraft** models (``Box(F)`` -> ``Discrete(3)``, trained on
  :func:`uas_sep_env.adapters.sb3.make_agent_vec_env`): every row of the ``(..., N, F)`` observation is
  put in the saved frame, divided by the saved frozen scale and goes through the shared
  network at once;
* **joint** models (``MultiInputPolicy`` on :func:`uas_sep_env.adapters.sb3.make_vec_env`'s
  ``{"active", "observation"}`` Dict -> ``MultiDiscrete([3] * N)``): the observation divided
  by the ``observation_scale`` of the ``.json`` beside the zip (if any), flattened after the
  ``active`` flags as SB3's ``CombinedExtractor`` does (keys in sorted order).

Deterministic policies take the arg-max (DQN: the greedy action); ``sample=True`` draws from
the categorical distribution with the policy's own generator (reseeded by ``reset(seed)``).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
import torch

from uas_sep_env.adapters.sb3_zip import ActorNetwork, build_actor, read_archive
from uas_sep_env.agent_observation import ObservationScale, agent_rows, check_frame
from uas_sep_env.baselines.policies import Policy
from uas_sep_env.layout import ObservationLayout

__all__ = ["SB3ActorPolicy", "SB3ModelPolicy", "load_sb3_policy"]

LOG = logging.getLogger(__name__)
HOLD = 1


class SB3ActorPolicy(Policy):
    """An SB3 actor rebuilt as plain torch (module docstring).

    Args:
        net: The actor network (:class:`~uas_sep_env.adapters.sb3_zip.ActorNetwork`).
        layout: The layout of the env flown.
        kind: ``"per_aircraft"`` or ``"joint"``.
        frame: Per-aircraft models: the observation frame they were trained in.
        scale: Per-aircraft: an :class:`ObservationScale`; joint: ``(F,)`` divisors or ``None``.
        deterministic: Arg-max (default) or sample.
        seed: Seed of the sampling generator.
        hold_inactive: Give aircraft not flying the hold code (MaskablePPO's masks).
    """

    name = "sb3"

    def __init__(self, net: ActorNetwork, layout: ObservationLayout, kind: str, frame: str = "world",
                 scale: Any = None, deterministic: bool = True, seed: int = 0, hold_inactive: bool = False) -> None:
        super().__init__(layout)
        if kind not in ("per_aircraft", "joint"):
            raise ValueError(f"kind must be 'per_aircraft' or 'joint', got {kind!r}")
        if kind == "per_aircraft" and not isinstance(scale, ObservationScale):
            raise TypeError(f"a per-aircraft policy needs an ObservationScale, got {type(scale).__name__}")
        self.net, self.kind, self.frame = net, kind, check_frame(frame)
        self.scale = scale if kind == "per_aircraft" or scale is None else torch.as_tensor(
            np.asarray(scale, dtype=np.float32))
        if kind == "joint" and self.scale is not None and tuple(self.scale.shape) != (layout.size,):
            raise ValueError(f"observation_scale must have {layout.size} entries, got {tuple(self.scale.shape)}")
        self.deterministic, self.hold_inactive = bool(deterministic), bool(hold_inactive)
        self._seed = int(seed)
        self._generator = torch.Generator().manual_seed(self._seed)

    def reset(self, seed: int | None = None) -> None:
        """Reseed the sampling generator (``seed`` or the constructor's)."""
        self._generator.manual_seed(self._seed if seed is None else int(seed))

    def logits(self, observation: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
        """``(..., N, 3)`` action logits (Q-values for DQN) for ``(..., N, F)`` rows in physical units."""
        observation = observation.to(torch.float32)
        if self.kind == "per_aircraft":
            return self.net(agent_rows(observation, self.layout, self.frame, self.scale))
        n = observation.shape[-2]
        rows = observation if self.scale is None else observation / self.scale.to(observation.device)
        flat = torch.cat([active.to(torch.float32), rows.reshape(*rows.shape[:-2], -1)], dim=-1)
        expected = self.net.sizes[0]
        if flat.shape[-1] != expected:
            raise ValueError(f"this joint model takes {expected} inputs (N (F + 1)); the env gives N = {n}, "
                             f"F = {observation.shape[-1]} ({flat.shape[-1]})")
        return self.net(flat).reshape(*observation.shape[:-1], -1)

    def act(self, observation: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            logits = self.logits(observation, active).cpu()
        if self.deterministic:
            codes = logits.argmax(-1)
        else:
            probs = torch.softmax(logits.reshape(-1, logits.shape[-1]), dim=-1)
            codes = torch.multinomial(probs, 1, generator=self._generator).reshape(logits.shape[:-1])
        if self.hold_inactive:
            codes = torch.where(active.cpu().bool(), codes, HOLD)
        return codes.to(torch.int64).to(observation.device)


class SB3Policy:
    """A live (in-memory) Stable-Baselines3 joint model as a package policy: callable on TensorDicts of
    :class:`~uas_sep_env.adapters.envs.torchrl_env.UASSepTorchEnv` (``("agents", "observation")`` and
    ``("agents", "active")`` -> ``("agents", "action")``), so :func:`uas_sep_env.apps.evaluation.evaluate`,
    ``uas-sep evaluate --policy model.zip`` and ``uas-sep benchmark`` can score it under any
    stage stack. SB3 models act on a whole ``UASSep-v0`` observation (all ``N`` slots, a
    ``MultiDiscrete`` action); each batch row is one such observation.

    Args:
        model: The SB3 model (``PPO``, ``MaskablePPO``, ...).
        layout: The observation layout the env provides.
        deterministic: Arg-max actions (default) or sampled.
        scale: Per-column scale ``(F,)`` to divide observations by first -- the training
            env's divisors (``ScaleObservation``'s frozen scale) when it was built with
            ``make_vec_env(scale_observations=True)`` (saved in the model's ``.json``);
            ``None``: raw physical units.
    """

    name = "sb3"

    def __init__(self, model: Any, layout: Any, deterministic: bool = True,
                 scale: Any = None) -> None:
        self.model = model
        self.layout = layout
        self.deterministic = bool(deterministic)
        self.scale = None if scale is None else np.asarray(scale, dtype=np.float32)
        if self.scale is not None and self.scale.shape != (layout.size,):
            raise ValueError(f"scale must have shape ({layout.size},), got {self.scale.shape}")

    @classmethod
    def load(cls, path: str, layout: Any, deterministic: bool = True, trust_pickle: bool = False) -> Any:
        """A ``.zip`` as a policy: :func:`~uas_sep_env.adapters.sb3_policy.load_sb3_policy` (reads tensors
        and plain fields only; ``trust_pickle=True`` hands the file to SB3's loader, which runs
        its pickles, and wraps the model in this class)."""
        return load_sb3_policy(path, layout, deterministic=deterministic, trust_pickle=trust_pickle)

    def reset(self, seed: int | None = None) -> None:
        """Nothing to reseed (SB3 samples from torch's global generator when not deterministic)."""

    def __call__(self, tensordict: Any) -> Any:
        import torch

        from uas_sep_env.keys import ACTION_KEY, ACTIVE_KEY, OBSERVATION_KEY

        observation = tensordict.get(OBSERVATION_KEY)
        active = tensordict.get(ACTIVE_KEY).reshape(observation.shape[:-1])
        rows = observation.detach().cpu().numpy().astype(np.float32)
        if self.scale is not None:
            rows = rows / self.scale
        obs = {"observation": rows,
               "active": active.detach().cpu().numpy().astype(np.int8)}
        kwargs: dict[str, Any] = {"deterministic": self.deterministic}
        if type(self.model).__name__ == "MaskablePPO":
            masks = np.ones((*active.shape, 3), dtype=bool)
            masks[~active.cpu().numpy()] = (False, True, False)
            kwargs["action_masks"] = masks.reshape(active.shape[0], -1)
        action, _ = self.model.predict(obs, **kwargs)
        tensordict.set(ACTION_KEY, torch.as_tensor(np.asarray(action, dtype=np.int64),
                                                   device=observation.device).reshape(active.shape))
        return tensordict


def _beside(path: Path) -> dict[str, Any]:
    meta_file = path.with_suffix(".json")
    if not meta_file.is_file():
        return {}
    try:
        meta = json.loads(meta_file.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ValueError(f"{meta_file}: not a JSON description of {path.name} ({error})") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{meta_file}: not a JSON object")
    return meta


def _per_aircraft_settings(description: dict[str, Any], file: Path, layout: ObservationLayout
                           ) -> tuple[str, ObservationScale]:
    if description.get("observation") != "per_aircraft":
        raise ValueError(f"{file}: a per-aircraft network ({layout.size} inputs, 3 actions) without a description "
                         "of its frame and scale (save it with uas_sep_env.adapters.sb3.save_model, or write "
                         "{'observation': 'per_aircraft', 'frame': ..., 'scale': {...}} beside it as "
                         f"{file.with_suffix('.json').name})")
    try:
        return check_frame(description.get("frame", "world")), ObservationScale.from_dict(description.get("scale"))
    except (TypeError, ValueError) as error:
        raise ValueError(f"{file}: a bad description ({error})") from None


class SB3ModelPolicy(Policy):
    """A live per-aircraft SB3 model (loaded by SB3 itself, ``trust_pickle``) as a package
    policy: every row through ``model.predict`` in one batch, in the saved frame and scale."""

    name = "sb3"

    def __init__(self, model: Any, layout: ObservationLayout, frame: str, scale: ObservationScale,
                 deterministic: bool = True) -> None:
        super().__init__(layout)
        self.model, self.frame, self.scale, self.deterministic = model, check_frame(frame), scale, deterministic

    def act(self, observation: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
        rows = agent_rows(observation.detach().cpu().numpy().astype(np.float32), self.layout, self.frame, self.scale)
        codes, _ = self.model.predict(rows.reshape(-1, self.layout.size), deterministic=self.deterministic)
        return torch.as_tensor(np.asarray(codes, dtype=np.int64).reshape(active.shape), device=observation.device)


def _trusted(file: Path, layout: ObservationLayout, deterministic: bool, meta: dict[str, Any]) -> Any:
    """SB3's own loader (unpickles the file: only for files the caller trusts)."""
    import gymnasium as gym

    LOG.warning("loading %s with SB3's loader (trust_pickle): its pickled entries run as code", file)
    try:
        description = read_archive(file).description or meta
    except ValueError:
        description = meta
    algorithm = description.get("algorithm", "PPO")
    if algorithm == "MaskablePPO":
        from sb3_contrib import MaskablePPO as Algorithm
    elif algorithm == "DQN":
        from stable_baselines3 import DQN as Algorithm
    else:
        from stable_baselines3 import PPO as Algorithm
    model = Algorithm.load(str(file), device="cpu")
    if isinstance(model.observation_space, gym.spaces.Box) and model.observation_space.shape == (layout.size,):
        frame, scale = _per_aircraft_settings(description, file, layout)
        return SB3ModelPolicy(model, layout, frame, scale, deterministic)
    return SB3Policy(model, layout, deterministic, description.get("observation_scale"))


def load_sb3_policy(path: str | Path, layout: ObservationLayout, *, deterministic: bool = True, seed: int = 0,
                    trust_pickle: bool = False) -> Any:
    """A ``.zip`` model as a policy, read without unpickling (module docstring).

    Args:
        path: The ``.zip``.
        layout: The observation layout of the env it will fly.
        deterministic: Arg-max actions (default) or sampled.
        seed: Seed of the sampling generator.
        trust_pickle: Hand the file to SB3's own loader, which *runs the pickles in it*; only
            for files you made yourself.

    Raises:
        FileNotFoundError: no such file.
        ValueError: a malformed, empty or foreign archive, or one that needs unpickling (one
            line, naming the file).
    """
    file = Path(path)
    meta = _beside(file) if file.is_file() else {}
    if trust_pickle:
        return _trusted(file, layout, deterministic, meta)
    archive = read_archive(file)
    net, family = build_actor(archive, file)
    if family == "dqn" and not deterministic:
        raise ValueError(f"{file}: a DQN model acts greedily; drop --sample / sample=True")
    description = archive.description or meta
    inputs, outputs = net.sizes[0], int(net.head.out_features)
    per_aircraft = inputs == layout.size and outputs == 3
    if per_aircraft:
        frame, scale = _per_aircraft_settings(description, file, layout)
        return SB3ActorPolicy(net, layout, "per_aircraft", frame, scale, deterministic, seed)
    n = outputs // 3
    if family == "actor_critic" and outputs % 3 == 0 and inputs == n * (layout.size + 1):
        hold = description.get("algorithm") == "MaskablePPO"
        return SB3ActorPolicy(net, layout, "joint", scale=description.get("observation_scale"),
                              deterministic=deterministic, seed=seed, hold_inactive=hold)
    raise ValueError(f"{file}: a network of {inputs} inputs and {outputs} outputs fits neither a per-aircraft "
                     f"model ({layout.size} -> 3) nor a joint one (N ({layout.size} + 1) -> 3 N) of this env")
