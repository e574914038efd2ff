"""Baseline policies."""

__all__: list[str] = []
