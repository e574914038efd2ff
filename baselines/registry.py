"""The one registry of policy names, and :func:`make_policy` -- a policy from a name, a
checkpoint file or an importable object.

Every command that takes a policy (``uas-sep evaluate``, ``benchmark``, ``trace``, ``render``,
``demo``, sweep files) resolves it here: a registered name (:data:`POLICIES`), a ``.pt`` PPO
checkpoint (:func:`~uas_sep_env.baselines.ppo.load_checkpoint`, weights only; a ``.pt`` with a
``.json`` beside it naming ``in_features`` and ``hidden`` is a shared per-aircraft MLP export,
:class:`~uas_sep_env.baselines.row_mlp.RowMLPPolicy`; a ``.pt`` BenchMARL export of
``uas_sep_env.adapters.benchmarl.export_policy`` is a
:class:`~uas_sep_env.adapters.benchmarl.BenchMARLPolicy`), a ``.zip`` Stable-Baselines3 model
(:mod:`uas_sep_env.adapters.sb3_policy`: tensors and plain fields only; a ``.zip`` is a pickle
container, and its pickles run only with ``trust_pickle=True``), or
``module:attribute``.

``module:attribute`` (the module is imported, so only name modules you trust):

* **A factory** -- a class, or a function whose parameters are all among ``seed`` and
  ``sample`` (none at all included) -- is called once with the keywords it names
  (``seed=``: the command's ``--seed``, an int; ``sample=``: ``--sample``, a bool); its result
  is the policy.
* **A TensorDict policy** -- a :class:`~uas_sep_env.baselines.policies.Policy`, a
  ``tensordict.nn.TensorDictModuleBase``, or an ``nn.Module`` with ``in_keys`` -- is called
  with the TorchRL TensorDict and writes ``("agents", "action")``.
* **Any other callable** is a policy on Gymnasium observations: it is called once per
  airspace per step with the ``UASSep-v0`` observation dict as NumPy arrays,
  ``{"observation": (N, F) float32, "active": (N,) int8}``, and returns ``N`` action codes in
  {0, 1, 2}; if its signature names ``seed`` / ``sample`` it also gets those keywords at every
  call. For example ``def policy(obs): return np.ones(obs["active"].shape, np.int64)`` holds
  speed (:class:`ObservationFunctionPolicy` adapts it).
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from uas_sep_env.layout import ObservationLayout

from .policies import HoldSpeed, Policy, RandomPolicy, RuleBasedPolicy

__all__ = ["PolicyEntry", "POLICIES", "policy_names", "make_policy", "register_policy",
           "ObservationFunctionPolicy", "POLICY_KEYWORDS"]

POLICY_KEYWORDS: tuple[str, ...] = ("seed", "sample")
"""The keywords ``module:attribute`` callables may name to receive ``--seed`` / ``--sample``."""


@dataclass(frozen=True)
class PolicyEntry:
    """A named policy.

    Attributes:
        name: The registry name.
        description: One line for ``--help`` and the leaderboard.
        build: ``(layout, seed, deterministic) -> policy``.
    """

    name: str
    description: str
    build: Callable[[ObservationLayout, int, bool], Any]


def _shipped(file_name: str) -> Callable[[ObservationLayout, int, bool], Any]:
    def build(layout: ObservationLayout, seed: int, deterministic: bool) -> Any:
        from .ppo import PPOPolicy, shipped_checkpoint_path

        path = shipped_checkpoint_path(file_name)
        if not path.is_file():
            raise FileNotFoundError(f"the shipped checkpoint {file_name} is not in this installation")
        return PPOPolicy.load(path, layout=layout, deterministic=deterministic, seed=seed)

    return build


# Loaders of the adapters' own formats, named as entry points (``module:attribute``, imported
# on first use, as Gymnasium's registry names its env classes): the registry is data in the
# policies layer and imports no adapter.
_SHIPPED_BENCHMARL = "uas_sep_env.adapters.benchmarl:load_shipped_policy"
_SB3_ZIP = "uas_sep_env.adapters.sb3_policy:load_sb3_policy"
_BENCHMARL_EXPORT = "uas_sep_env.adapters.benchmarl:BenchMARLPolicy"


def _benchmarl(layout: ObservationLayout) -> Any:
    return _attribute(_SHIPPED_BENCHMARL)(layout)


POLICIES: dict[str, PolicyEntry] = {
    entry.name: entry for entry in (
        PolicyEntry("ppo", "shipped nominal PPO (attention network, TorchRL)", _shipped("ppo_nominal.pt")),
        PolicyEntry("ppo-robust", "shipped PPO fine-tuned under R-contamination GNSS degradation",
                    _shipped("ppo_robust.pt")),
        PolicyEntry("ppo-lagrangian", "shipped PPO-Lagrangian (episode NMAC-cost limit), trained under "
                    "R-contamination GNSS degradation", _shipped("ppo_lagrangian.pt")),
        PolicyEntry("benchmarl", "shipped BenchMARL IPPO (shared MLP, exported to plain torch)",
                    lambda layout, seed, det: _benchmarl(layout)),
        PolicyEntry("hold", "no control: hold the cruise speed", lambda layout, seed, det: HoldSpeed()),
        PolicyEntry("random", "uniformly random codes (own generator)",
                    lambda layout, seed, det: RandomPolicy(seed=seed)),
        PolicyEntry("rule", "closest-point-of-approach prediction with right of way",
                    lambda layout, seed, det: RuleBasedPolicy(layout)),
    )
}
"""Registered policy names (shipped checkpoints register themselves here as they ship)."""


def register_policy(entry: PolicyEntry) -> None:
    """Add a named policy (a name already taken raises ``ValueError``)."""
    if entry.name in POLICIES:
        raise ValueError(f"policy name {entry.name!r} is already registered")
    POLICIES[entry.name] = entry


def policy_names() -> tuple[str, ...]:
    """Registered names, in registration order."""
    return tuple(POLICIES)


class ObservationFunctionPolicy(Policy):
    """A plain function on ``UASSep-v0`` observations as a :class:`Policy` (so it also runs on
    TensorDicts in the batched evaluators).

    Args:
        function: ``function(obs, **keywords) -> (N,) codes``, where ``obs`` is
            ``{"observation": (N, F) float32, "active": (N,) int8}`` (NumPy, one airspace).
        name: For messages (the ``module:attribute`` spec).
        keywords: Passed at every call (``seed`` / ``sample`` when ``function`` names them).

    Raises (at a call):
        ValueError: the function returns something that is not ``N`` codes in {0, 1, 2}.
    """

    def __init__(self, function: Any, name: str = "policy", keywords: dict[str, Any] | None = None) -> None:
        super().__init__(None)
        if not callable(function):
            raise TypeError(f"policy {name!r} is not callable (got {type(function).__name__})")
        self.function = function
        self.name = name
        self.keywords = dict(keywords or {})

    def act(self, observation: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
        n = observation.shape[-2]
        rows = observation.detach().cpu().numpy().astype(np.float32, copy=False).reshape(-1, n, observation.shape[-1])
        flying = active.detach().cpu().numpy().astype(np.int8).reshape(-1, n)
        codes = np.empty(flying.shape, dtype=np.int64)
        for b in range(rows.shape[0]):  # one call per airspace: exactly what UASSep-v0 observes
            codes[b] = self._codes(self.function({"observation": rows[b], "active": flying[b]}, **self.keywords), n)
        return torch.from_numpy(codes.reshape(observation.shape[:-1])).to(observation.device)

    def _codes(self, result: Any, n: int) -> np.ndarray:
        try:
            codes = np.asarray(result.detach().cpu() if isinstance(result, torch.Tensor) else result)
        except Exception as exc:  # noqa: BLE001 - report what came back, whatever it is
            raise ValueError(f"policy {self.name!r} returned {type(result).__name__}, not {n} action codes") from exc
        if codes.shape != (n,) or not (np.issubdtype(codes.dtype, np.integer) or codes.dtype == bool):
            raise ValueError(f"policy {self.name!r} must return {n} integer action codes in {{0, 1, 2}} "
                             f"(shape ({n},)), got {codes.dtype} shape {codes.shape}")
        if codes.size and (codes.min() < 0 or codes.max() > 2):
            raise ValueError(f"policy {self.name!r} returned codes outside {{0, 1, 2}} "
                             f"(min {codes.min()}, max {codes.max()})")
        return codes


def _attribute(spec: str) -> Any:
    module_name, _, attribute = spec.partition(":")
    if not module_name or not attribute:
        raise ValueError(f"policy {spec!r}: write module:attribute, e.g. mypackage.policies:policy")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ImportError(f"policy {spec!r}: cannot import module {module_name!r}: {exc}") from exc
    target: Any = module
    for part in attribute.split("."):
        if not hasattr(target, part):
            raise ValueError(f"policy {spec!r}: {module_name!r} has no attribute {attribute!r}")
        target = getattr(target, part)
    return target


def _named_keywords(target: Any, values: dict[str, Any]) -> tuple[dict[str, Any], bool]:
    """The ``values`` whose names ``target``'s signature has, and whether it has other parameters."""
    try:
        parameters = inspect.signature(target).parameters
    except (TypeError, ValueError):  # a builtin without a signature
        return {}, True
    named = {k: v for k, v in values.items() if k in parameters}
    others = any(name not in values and p.kind not in (p.VAR_KEYWORD,) for name, p in parameters.items())
    return named, others


def _takes_tensordicts(target: Any) -> bool:
    from tensordict.nn import TensorDictModuleBase
    from torch import nn

    return isinstance(target, Policy | TensorDictModuleBase) or (
        isinstance(target, nn.Module) and hasattr(target, "in_keys"))


def _import(spec: str, seed: int, sample: bool) -> Any:
    """``module:attribute`` resolved as the module docstring says."""
    target = _attribute(spec)
    values = {"seed": seed, "sample": sample}
    named, others = _named_keywords(target, values)
    if isinstance(target, type) or (inspect.isfunction(target) and not others):
        try:
            target = target(**named)  # a class or a factory
        except TypeError as exc:
            raise TypeError(f"policy {spec!r}: calling the factory with {named or 'no arguments'} failed: "
                            f"{exc}") from exc
        named, _ = _named_keywords(target, values) if not _takes_tensordicts(target) else ({}, False)
    if not callable(target):
        raise TypeError(f"policy {spec!r} is not callable (got {type(target).__name__})")
    if _takes_tensordicts(target):
        return target
    return ObservationFunctionPolicy(target, spec, named)


def _is_row_mlp_export(path: Path) -> bool:
    """Whether ``path`` is a shared per-aircraft MLP export (:mod:`~uas_sep_env.baselines.row_mlp`:
    a ``.json`` beside it naming ``in_features`` and ``hidden``), not a PPO checkpoint."""
    import json

    fields = path.with_suffix(".json")
    if not fields.is_file():
        return False
    try:
        data = json.loads(fields.read_text())
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and {"in_features", "hidden"} <= set(data)


def _is_benchmarl_export(path: Path) -> bool:
    """Whether ``path`` is a BenchMARL actor export (:meth:`uas_sep_env.adapters.benchmarl.BenchMARLPolicy.save`),
    read weights-only; anything unreadable is left to the PPO loader's own errors."""
    import pickle

    if not path.is_file():
        return False
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, AttributeError):
        return False
    return isinstance(payload, dict) and payload.get("kind") == "benchmarl-shared-mlp-actor"


def make_policy(spec: str, layout: ObservationLayout, *, seed: int = 0, sample: bool = False,
                trust_pickle: bool = False) -> Any:
    """A policy from a registered name, a checkpoint file or ``module:attribute``.

    Args:
        spec: See the module docstring.
        layout: The observation layout of the env the policy will fly.
        seed: Seed of the policy's own generator (random and sampled policies; passed as
            ``seed=`` to ``module:attribute`` callables that name it).
        sample: Sample stochastic policies (PPO) instead of taking the arg-max (``sample=``
            for ``module:attribute`` callables that name it).
        trust_pickle: Load a ``.zip`` with SB3's own loader, which runs the pickles it holds
            (only for files you trust); by default nothing in a ``.zip`` is unpickled.

    Returns:
        A callable on TensorDicts writing ``("agents", "action")`` (and, for
        :class:`Policy` objects, on Gymnasium observations too).

    Raises:
        ValueError: an unknown name (the message lists the choices) or a bad file.
        FileNotFoundError: a checkpoint path that does not exist.
    """
    if not isinstance(spec, str) or not spec:
        raise TypeError(f"policy must be a non-empty string, got {spec!r}")
    if spec in POLICIES:
        return POLICIES[spec].build(layout, seed, not sample)
    path = Path(spec)
    if path.suffix == ".pt" and _is_row_mlp_export(path):
        from .row_mlp import RowMLPPolicy

        return RowMLPPolicy.load(path, layout=layout, deterministic=not sample, seed=seed)
    if path.suffix == ".pt" and _is_benchmarl_export(path):
        if sample:
            raise ValueError(f"{spec} is a BenchMARL export, which acts by arg-max only; drop --sample")
        return _attribute(_BENCHMARL_EXPORT).load(path, layout=layout)
    if path.suffix == ".pt":
        from .ppo import PPOPolicy

        return PPOPolicy.load(path, layout=layout, deterministic=not sample, seed=seed)
    if path.suffix == ".zip":
        return _attribute(_SB3_ZIP)(path, layout, deterministic=not sample, seed=seed, trust_pickle=trust_pickle)
    if ":" in spec:
        return _import(spec, seed, sample)
    raise ValueError(f"unknown policy {spec!r}; choose a registered name {policy_names()}, a .pt PPO "
                     "checkpoint, a .zip Stable-Baselines3 model, or module:attribute")
