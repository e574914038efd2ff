"""What the SB3 adapters (:mod:`uas_sep_env.adapters.sb3`, :mod:`uas_sep_env.adapters.sb3_agents`) read from the
Gymnasium vector stack they wrap: its layers, the nearest one holding an attribute, and the
one set of reset options a batched env can take."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym

__all__ = ["vector_layers", "nearest_layer", "uniform_options"]


def vector_layers(envs: gym.vector.VectorEnv) -> list[Any]:
    """The vector wrapper stack, outermost first, down to the base vector env."""
    layers = [envs]
    while isinstance(layers[-1], gym.vector.VectorWrapper):
        layers.append(layers[-1].env)
    return layers


def nearest_layer(envs: gym.vector.VectorEnv, name: str) -> Any:
    """The outermost layer of ``envs`` that has attribute ``name``, or ``None``."""
    for layer in vector_layers(envs):
        if hasattr(layer, name):
            return layer
    return None


def uniform_options(options: Sequence[dict[str, Any]], sub_envs: str, owner: str) -> dict[str, Any]:
    """The one options dict every sub-env was given (a copy).

    Args:
        options: One dict per sub-env (SB3's ``set_options``).
        sub_envs: What the sub-envs are, for the message (``"rows"``, ``"slots"``).
        owner: The adapter's class name, which sets ``reset_mask`` itself.

    Raises:
        ValueError: The sub-envs got different options, or ``reset_mask`` was given.
    """
    first = options[0]
    if any(o != first for o in options[1:]):
        raise ValueError(f"the sub-envs are {sub_envs} of one batched env: set_options must give every "
                         "sub-env the same options")
    if "reset_mask" in first:
        raise ValueError(f"options['reset_mask'] is {owner}'s own; do not set it")
    return dict(first)
