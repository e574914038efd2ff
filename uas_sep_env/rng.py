"""Counter-based random numbers: a draw is a pure function of (key, counters).

Stages (threat models, filters) need random numbers that do not depend on how episodes are
batched: row ``b`` of a 256-row TorchRL env, sub-env ``b`` of a Gymnasium vector env and a
single ``UASSep-v0`` seeded like that row must see the same draws, and a sweep's records
must not depend on its chunk size. A stateful generator shared by a batch cannot give
that; a *counter-based* generator can: every number is ``hash(key, counter...)``, with the
key derived from the row's episode seed and the counters naming the draw (simulation
time, aircraft slot, draw index). The hash is the SplitMix64 finaliser (Steele, Lea &
Flood 2014), computed with wrapping int64 tensor arithmetic, so it runs batched on any
device with no Python loop and no generator state.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["mix64", "combine", "uniform", "normal", "box_muller", "box_muller_of", "derive_key", "MAX_SEED"]

MAX_SEED = 2**32
"""Seeds are ints in ``[0, MAX_SEED)``: torch's CPU generator keeps only 32 bits of a seed,
so larger seeds would silently alias smaller ones; they are rejected instead."""

_C1 = 0xBF58476D1CE4E5B9 - 2**64  # SplitMix64 multipliers as signed int64
_C2 = 0x94D049BB133111EB - 2**64
_GOLDEN = 0x9E3779B97F4A7C15 - 2**64


def _shift_right(x: torch.Tensor, bits: int) -> torch.Tensor:
    """Logical right shift of int64 (torch's ``>>`` is arithmetic on signed ints)."""
    return torch.bitwise_and(torch.bitwise_right_shift(x, bits), (1 << (64 - bits)) - 1)


def mix64(x: torch.Tensor) -> torch.Tensor:
    """SplitMix64 finaliser of an int64 tensor (a bijection on 64-bit words)."""
    x = torch.bitwise_xor(x, _shift_right(x, 30)) * _C1
    x = torch.bitwise_xor(x, _shift_right(x, 27)) * _C2
    return torch.bitwise_xor(x, _shift_right(x, 31))


def combine(key: torch.Tensor, *counters: torch.Tensor | int) -> torch.Tensor:
    """``hash(key, c_1, ..., c_m)`` as int64, broadcasting the operands.

    Args:
        key: int64 tensor of keys (e.g. one per batch row, shape ``(B, 1, ...)``).
        counters: int64 tensors or Python ints naming the draw.
    """
    h = key
    for c in counters:
        h = mix64(torch.bitwise_xor(h, mix64(torch.as_tensor(c, dtype=torch.int64, device=key.device)
                                             * _GOLDEN + 1)))
    return h


def uniform(key: torch.Tensor, *counters: torch.Tensor | int,
            dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Uniform numbers in ``[0, 1)`` from :func:`combine` (53 random bits, then ``dtype``)."""
    bits = _shift_right(combine(key, *counters), 11)
    return (bits.to(torch.float64) * 2.0**-53).to(dtype)


def normal(key: torch.Tensor, *counters: torch.Tensor | int,
           dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Standard normal numbers (Box-Muller on two :func:`uniform` streams)."""
    u1 = uniform(key, *counters, 0, dtype=torch.float64)
    u2 = uniform(key, *counters, 1, dtype=torch.float64)
    return box_muller(u1, u2, dtype)


def box_muller(u1: torch.Tensor, u2: torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Standard normals of float64 uniforms ``u1``, ``u2`` in ``[0, 1)`` (the cosine branch),
    rounded to ``dtype``."""
    return box_muller_of(torch.neg(u1), torch.mul(u2, 2.0 * torch.pi), dtype)


def box_muller_of(negated: torch.Tensor, angle: torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """:func:`box_muller` of ``-u1`` and ``2 pi u2`` (float64; both consumed: written in place).
    A compiled caller that hashes the uniforms hands these over (the negation is exact and
    ``2 pi u2`` one rounding, as here)."""
    # sqrt(-2 log1p(-u1)) cos(2 pi u2), in place (the same roundings as the out-of-place
    # expression; 1 - u1 in (0, 1]: finite)
    return negated.log1p_().mul_(-2.0).sqrt_().mul_(angle.cos_()).to(dtype)


def derive_key(seed: int, *tags: int) -> int:
    """A 63-bit key from a seed and integer tags (NumPy ``SeedSequence``: no aliasing of
    distinct seeds, decorrelated streams for distinct tags)."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be an int >= 0, got {seed!r}")
    state = np.random.SeedSequence([int(seed), *(int(t) for t in tags)]).generate_state(2, np.uint32)
    return (int(state[0]) << 31) ^ int(state[1])
