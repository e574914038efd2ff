"""The SplitMix64 draws of the random threat models, as scalar compiled functions (numba).

One definition of each draw, shared by the fused sensing pass
(:mod:`uas_sep_env.simulator.sensing_kernel`) and the post-hoc pair kernels
(:mod:`uas_sep_env.filters.pair_kernel`); :mod:`uas_sep_env.rng` and
:mod:`uas_sep_env.filters.degradation` are the torch reference they equal. A leaf module
(numpy and numba only).
"""

from __future__ import annotations

import numpy as np

try:  # numba is a dependency; without it the torch functions serve
    import numba
except ImportError:  # pragma: no cover - exercised only where numba is absent
    numba = None

__all__ = ["AVAILABLE", "mix64", "draw_top", "contamination_rate", "uniform_draw"]

AVAILABLE = numba is not None
"""Whether the draws compile here (numba importable)."""


def mix64(x):  # pragma: no cover - compiled by numba
    """SplitMix64 finaliser on uint64 (wrapping; ``>>`` is logical on unsigned words), as
    :func:`uas_sep_env.rng.mix64`. Shared by
    :mod:`uas_sep_env.simulator.sensing_kernel` and :mod:`uas_sep_env.filters.pair_kernel` (a fixed
    function: numba's cache of a caller in another file would not see it change)."""
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def draw_top(base, counter, bits):  # pragma: no cover - compiled by numba
    """The top ``bits`` bits (uint64) of the SplitMix64 draw ``counter`` (uint64) of the stream
    with base ``base``, as :func:`uas_sep_env.filters.degradation` draws its uniforms."""
    golden = np.uint64(0x9E3779B97F4A7C15)
    mask = (np.uint64(1) << np.uint64(bits)) - np.uint64(1)
    return (mix64(base + counter * golden) >> np.uint64(64 - bits)) & mask


def contamination_rate(base, aircraft, bits, scale, threshold, kappa_pos, kappa_speed, direction,
                       one):  # pragma: no cover - compiled by numba
    """R-contamination coefficients ``(2 d hit kappa_p, d hit kappa_v, hit kappa_p)`` of the
    observation row of ``aircraft`` (slot) in the batch row with stream base ``base``
    (uint64): its uniform ``u`` is one SplitMix64 draw from ``(key, step, aircraft)``, as
    :func:`uas_sep_env.filters.degradation.row_uniforms` draws it (``top * 2**-bits`` is
    exact, so comparing it in float64 orders it as torch's comparison in the dtype does),
    ``hit = u < R``, and the coefficients are computed in the dtype as torch computes them.
    Shared as :func:`mix64` is."""
    hit = (draw_top(base, np.uint64(aircraft + 1), bits) * scale < threshold) * one
    dp = hit * kappa_pos
    return (direction + direction) * dp, direction * (hit * kappa_speed), dp


def uniform_draw(base, counter, bits, scale):  # pragma: no cover - compiled by numba
    """``2 u - 1`` (float64, exact in the rows' dtype) for the draw ``counter`` (uint64) of the
    stream with base ``base``: one SplitMix64 draw, as
    :func:`uas_sep_env.filters.degradation.row_uniforms` / ``pair_uniforms`` draw the uniform
    model's noise. Shared as :func:`mix64` is."""
    return draw_top(base, counter, bits) * scale * 2.0 - 1.0


if numba is not None:
    mix64 = numba.njit(cache=True, nogil=True, inline="always")(mix64)
    draw_top = numba.njit(cache=True, nogil=True, inline="always")(draw_top)
    contamination_rate = numba.njit(cache=True, nogil=True)(contamination_rate)
    uniform_draw = numba.njit(cache=True, nogil=True, inline="always")(uniform_draw)
