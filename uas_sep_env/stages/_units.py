"""Stages read observations in the layout's physical units (m, m/s, rad); refuse rescaled ones.

A threat model or a filter placed after a transform that rescales the observation (TorchRL's
``ObservationNorm`` / ``VecNorm``, this package's ``ScaleObservation``, Gymnasium's
``NormalizeObservation`` on a flattened copy, ...) would run its metre-based math on scaled
numbers without a word. Stages only ever *widen* the bounds of the layout they read, so the
declared bounds of the observations reaching a stage must contain the layout's own bounds;
TorchRL's normalising transforms are also refused by class (a scale below one would widen the
bounds and pass the bounds test).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from uas_sep_env.layout import ObservationLayout

__all__ = ["check_physical_bounds", "RESCALING_TRANSFORMS"]

RESCALING_TRANSFORMS: tuple[str, ...] = ("ObservationNorm", "VecNorm", "VecNormV2")
"""TorchRL transforms (by class name) that rescale the keys they read."""

_ADVICE = ("stages read the layout's physical units (m, m/s, rad): put the threat models and filters innermost, "
           "next to the env, and rescaling or normalising outermost")


def check_physical_bounds(low: Any, high: Any, layout: ObservationLayout, where: str) -> None:
    """Refuse observation bounds ``(..., F)`` that do not contain ``layout``'s bounds.

    Raises:
        TypeError: naming ``where`` (the stage adapter) and what to do.
    """
    base_low, base_high = (np.asarray(x, dtype=np.float64) for x in layout.bounds())
    low = np.asarray(low, dtype=np.float64).reshape(-1, layout.size)
    high = np.asarray(high, dtype=np.float64).reshape(-1, layout.size)
    tolerance = 1e-4 * np.maximum(1.0, np.abs(base_high))
    inside = (low > base_low + tolerance) | (high < base_high - tolerance)
    if inside.any():
        feature = int(np.flatnonzero(inside.any(axis=0))[0])
        raise TypeError(f"{where}: the observations it receives are not in physical units (feature {feature} is "
                        f"declared in [{low[:, feature].min():g}, {high[:, feature].max():g}], its layout's range is "
                        f"[{base_low[feature]:g}, {base_high[feature]:g}]: a rescaling transform or wrapper sits "
                        f"before it); {_ADVICE}")


def check_no_rescaling_before(transforms: Any, key: Any, where: str) -> None:
    """Refuse TorchRL transforms of :data:`RESCALING_TRANSFORMS` among ``transforms`` (those
    before the stage) that read ``key``.

    Raises:
        TypeError: naming the transform, ``where`` and what to do.
    """
    for transform in transforms or ():
        if type(transform).__name__ in RESCALING_TRANSFORMS and key in list(getattr(transform, "in_keys", ()) or ()):
            raise TypeError(f"{where} is placed after {type(transform).__name__}, which rescales {key}; {_ADVICE}")
