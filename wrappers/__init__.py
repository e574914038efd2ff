"""Gymnasium wrappers: GNSS degradation and runtime safety filters."""

__all__: list[str] = []
