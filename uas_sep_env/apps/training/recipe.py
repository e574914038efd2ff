"""Named training recipes: committed JSON files of :class:`TrainConfig` fields.

A recipe is a file ``uas_sep_env/apps/training/recipes/<name>.json`` holding one JSON object of
``TrainConfig`` fields (unknown fields are refused) and an optional ``"_about"`` string that
says what the recipe is for and what it was measured to do. ``uas-sep train --recipe NAME``
starts from it; ``--config`` and explicit flags override its fields, in that order.
"""

from __future__ import annotations

from importlib import resources
from typing import Any

from uas_sep_env.apps.training.config import TrainConfig
from uas_sep_env.files import parse_table

__all__ = ["recipe_names", "recipe_values", "load_recipe", "ABOUT_KEY"]

ABOUT_KEY = "_about"
"""The key of a recipe's description (not a config field; dropped before validation)."""

_PACKAGE = "uas_sep_env.apps.training"
_FOLDER = "recipes"


def recipe_names() -> tuple[str, ...]:
    """The shipped recipes' names, sorted."""
    folder = resources.files(_PACKAGE).joinpath(_FOLDER)
    return tuple(sorted(p.name.removesuffix(".json") for p in folder.iterdir() if p.name.endswith(".json")))


def recipe_values(name: str) -> dict[str, Any]:
    """The ``TrainConfig`` fields of recipe ``name`` (lists as tuples, ``_about`` dropped).

    Raises:
        ValueError: ``name`` is not a shipped recipe (the message lists them).
    """
    names = recipe_names()
    if not isinstance(name, str) or name not in names:
        raise ValueError(f"recipe must be one of {list(names)}, got {name!r}")
    path = resources.files(_PACKAGE).joinpath(_FOLDER, f"{name}.json")
    data = parse_table(path.read_text(encoding="utf-8"), path, "recipe", "json")  # type: ignore[arg-type]
    data.pop(ABOUT_KEY, None)
    return {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}


def load_recipe(name: str, **overrides: Any) -> TrainConfig:
    """The validated :class:`TrainConfig` of recipe ``name`` with ``overrides`` applied."""
    return TrainConfig.from_dict({**recipe_values(name), **overrides})
