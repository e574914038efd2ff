"""The one registry of policy names, and :func:`make_policy` -- a policy from a name, a
checkpoint file or an importable object.

Every command that takes a policy (``uas-sep evaluate``, ``benchmark``, ``render``, ``demo``,
sweep files) resolves it here: a registered name (:data:`POLICIES`), a ``.pt`` PPO checkpoint
(:func:`~uas_sep_env.baselines.ppo.load_checkpoint`, weights only), a ``.zip``
Stable-Baselines3 model (:mod:`uas_sep_env.sb3_policy`: tensors and plain fields only; a
``.zip`` is a pickle container, and its pickles run only with ``trust_pickle=True``), or ``module:attribute`` naming any
callable on ``UASSep-v0`` observations / TensorDicts (a :class:`Policy`, a TensorDict module,
or a zero-argument factory of one).
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from uas_sep_env.layout import ObservationLayout

from .policies import HoldSpeed, RandomPolicy, RuleBasedPolicy

__all__ = ["PolicyEntry", "POLICIES", "policy_names", "make_policy", "register_policy"]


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


def _benchmarl(layout: ObservationLayout) -> Any:
    from uas_sep_env.benchmarl import load_shipped_policy

    return load_shipped_policy(layout)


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


def _import(spec: str) -> Any:
    module_name, _, attribute = spec.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ImportError(f"policy {spec!r}: cannot import module {module_name!r}: {exc}") from exc
    target: Any = module
    for part in attribute.split("."):
        if not hasattr(target, part):
            raise ValueError(f"policy {spec!r}: {module_name!r} has no attribute {attribute!r}")
        target = getattr(target, part)
    if isinstance(target, type) or (inspect.isfunction(target) and not inspect.signature(target).parameters):
        target = target()  # a class or a zero-argument factory
    if not callable(target):
        raise TypeError(f"policy {spec!r} is not callable (got {type(target).__name__})")
    return target


def make_policy(spec: str, layout: ObservationLayout, *, seed: int = 0, sample: bool = False,
                trust_pickle: bool = False) -> Any:
    """A policy from a registered name, a checkpoint file or ``module:attribute``.

    Args:
        spec: See the module docstring.
        layout: The observation layout of the env the policy will fly.
        seed: Seed of the policy's own generator (random and sampled policies).
        sample: Sample stochastic policies (PPO) instead of taking the arg-max.
        trust_pickle: Load a ``.zip`` with SB3's own loader, which runs the pickles it holds
            (only for files you trust); by default nothing in a ``.zip`` is unpickled.

    Returns:
        A callable on TensorDicts writing ``("agents", "action")`` (and, for
        :class:`Policy` objects, on Gymnasium observations too).

    Raises:
        ValueError: an unknown name (the message lists the choices), a bad file, or a
            ``.zip`` that would need unpickling (without ``trust_pickle``).
        FileNotFoundError: a checkpoint path that does not exist.
    """
    if not isinstance(spec, str) or not spec:
        raise TypeError(f"policy must be a non-empty string, got {spec!r}")
    if spec in POLICIES:
        return POLICIES[spec].build(layout, seed, not sample)
    path = Path(spec)
    if path.suffix == ".pt":
        from .ppo import PPOPolicy

        return PPOPolicy.load(path, layout=layout, deterministic=not sample, seed=seed)
    if path.suffix == ".zip":
        from uas_sep_env.sb3_policy import load_sb3_policy

        return load_sb3_policy(path, layout, deterministic=not sample, seed=seed, trust_pickle=trust_pickle)
    if ":" in spec:
        return _import(spec)
    raise ValueError(f"unknown policy {spec!r}; choose a registered name {policy_names()}, a .pt PPO "
                     "checkpoint, a .zip Stable-Baselines3 model, or module:attribute")
