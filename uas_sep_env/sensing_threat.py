"""A threat model applied by the simulator's sensing pass while it writes the rows.

A post-hoc threat stage reads back every intruder slot the sensing pass has just written,
gathers the pairs, takes ``cos``/``sin`` of both headings and writes the rows again: inside a
``B = 256`` step that is ~0.7 ms, most of it memory traffic on rows that left the cache. The
fused sensing kernel (:mod:`uas_sep_env.sensing_kernel`) can instead write each kept slot
already degraded, while the pair is in registers. A :class:`SensingThreat` carries what it
needs: per-batch-row coefficients prepared exactly as the post-hoc kernel prepares them, so
the rows are equal bit for bit (``tests/stages/test_in_sensing.py``).

Only the adversarial degradation (:class:`~uas_sep_env.stages.threats.AdversarialDegradation`)
has this form: it is stateless, deterministic and reads nothing but the truth the sensing pass
holds. The simulator applies a threat only while an adapter has set it
(:meth:`~uas_sep_env.core.BatchedAirspace.sense_under`) and records which rows carry it, so
the adapter knows whether its stage still has to run (:mod:`uas_sep_env.stages._in_sensing`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["SensingThreat", "OwnerDraws", "HeadingDirections"]


@dataclass(frozen=True, eq=False)
class OwnerDraws:
    """The R-contamination model's per-aircraft draw, made while sensing: each observation row
    ``(b, i)`` is fully degraded when its uniform (a pure function of the row's episode key,
    the stage's salt, the step and ``i``, :mod:`uas_sep_env.rng`) is below ``R_b``.

    Attributes:
        threshold: ``(B,)`` ``R`` per batch row, in the simulator's dtype.
        kappa_pos_m, kappa_speed_mps: The bounds (m, m/s).
        salt: The stage's stream salt (:attr:`~uas_sep_env.stages.Stage.stream_salt`).
    """

    threshold: np.ndarray
    kappa_pos_m: float
    kappa_speed_mps: float
    salt: int

    def matches(self, other: OwnerDraws) -> bool:
        return (self.salt == other.salt and self.kappa_pos_m == other.kappa_pos_m
                and self.kappa_speed_mps == other.kappa_speed_mps
                and np.array_equal(self.threshold, other.threshold))


@dataclass(frozen=True, eq=False)
class SensingThreat:
    """The adversarial degradation of every observation row the sensing pass writes.

    Attributes:
        alpha: ``(B,)`` the ranking barrier's ``alpha_s`` (s) per batch row, in the
            simulator's dtype.
        hide: ``adversary == "hide_danger"`` (``sign(0)`` counts as ``+1`` then).
        source: The stage that asked for it (threats from different stages never match).
        rates: ``(3, B)`` per batch row: ``2 d R kappa_p`` (m), ``d R kappa_v`` (m/s) and
            ``R kappa_p`` (m), with ``d = +1`` hiding danger, ``-1`` showing it; ``None``
            with ``draws``.
        draws: The R-contamination model instead (rates per aircraft, drawn while sensing).
    """

    alpha: np.ndarray
    hide: bool
    source: object
    rates: np.ndarray | None = None
    draws: OwnerDraws | None = None

    def __post_init__(self) -> None:
        if (self.rates is None) == (self.draws is None):
            raise ValueError("a sensing threat has either rates or draws")
        a = self.alpha
        if not isinstance(a, np.ndarray) or a.ndim != 1:
            raise ValueError(f"alpha must be a (B,) array, got {getattr(a, 'shape', a)!r}")
        if a.dtype not in (np.float32, np.float64):
            raise TypeError(f"alpha must be float32 or float64, got {a.dtype}")
        arrays = [("rates", self.rates, (3, a.shape[0]))] if self.rates is not None else []
        if self.draws is not None:
            arrays.append(("threshold", self.draws.threshold, (a.shape[0],)))
        for name, array, shape in arrays:
            if not isinstance(array, np.ndarray) or array.shape != shape or array.dtype != a.dtype:
                raise ValueError(f"{name} must be a {shape} {a.dtype} array, got "
                                 f"{getattr(array, 'shape', array)!r} {getattr(array, 'dtype', '')}")

    @property
    def num_rows(self) -> int:
        """``B``, the batch rows the threat covers."""
        return int(self.alpha.shape[0])

    @property
    def dtype(self) -> np.dtype:
        return self.alpha.dtype

    def matches(self, other: SensingThreat | None) -> bool:
        """Whether ``other`` writes the same rows (same stage, sign and parameters)."""
        if other is self:
            return True
        if other is None or other.source is not self.source or other.hide != self.hide \
                or other.dtype != self.dtype or not np.array_equal(other.alpha, self.alpha):
            return False
        if self.rates is not None:
            return other.rates is not None and np.array_equal(other.rates, self.rates)
        return other.draws is not None and self.draws.matches(other.draws)

    def kernel_rates(self, index: np.ndarray | None, stream_base: Callable[[int], np.ndarray]
                     ) -> tuple[np.ndarray, np.ndarray, tuple[float, float], np.ndarray]:
        """``(rates, draw_base, kappa, alpha)`` for the batch rows ``index`` (all if ``None``),
        as :func:`uas_sep_env.sensing_kernel.sense_rows` takes them; ``stream_base(salt)``
        gives those rows' ``(R,)`` int64 ``hash(hash(episode key, salt), step)`` (called only
        for draws, while sensing: the step is the one the rows are written for)."""
        alpha = self.alpha if index is None else self.alpha[index]
        if self.rates is not None:
            rates = self.rates if index is None else np.ascontiguousarray(self.rates[:, index])
            return rates, _NO_DRAWS, (0.0, 0.0), alpha
        d = self.draws
        threshold = d.threshold if index is None else d.threshold[index]
        return threshold[None, :], stream_base(d.salt), (d.kappa_pos_m, d.kappa_speed_mps), alpha


_NO_DRAWS = np.zeros(0, np.int64)


class HeadingDirections:
    """``cos``/``sin`` of every aircraft's heading for the sensing threat, taken by torch (as
    the post-hoc stage takes them; elementwise, so equal per aircraft and per gathered pair)
    and recomputed only where a heading changed since the last full-batch call: headings
    follow route segments, so from one step to the next only aircraft turning at a waypoint
    or spawning change."""

    def __init__(self) -> None:
        self._heading: np.ndarray | None = None
        self._cos: np.ndarray | None = None
        self._sin: np.ndarray | None = None

    def of(self, heading: np.ndarray, whole_batch: bool) -> tuple[np.ndarray, np.ndarray]:
        """``(cos, sin)`` of ``(R, N)`` headings (rad); ``whole_batch``: these are every row
        of the simulator (then kept for the next call). The arrays returned are read-only
        to the caller and valid until the next call."""
        import torch  # the package depends on torch; kept local so this module stays light

        last = self._heading
        if whole_batch and last is not None and last.shape == heading.shape and last.dtype == heading.dtype:
            changed = np.flatnonzero(heading != last)  # NaN != NaN: recomputed, as it should be
            if changed.size:
                angle = torch.from_numpy(np.ascontiguousarray(heading.reshape(-1)[changed]))
                self._cos.reshape(-1)[changed] = torch.cos(angle).numpy()
                self._sin.reshape(-1)[changed] = torch.sin(angle).numpy()
                last.reshape(-1)[changed] = heading.reshape(-1)[changed]
            return self._cos, self._sin
        angle = torch.from_numpy(np.ascontiguousarray(heading))
        cos, sin = torch.cos(angle).numpy(), torch.sin(angle).numpy()
        if whole_batch:
            self._heading, self._cos, self._sin = heading.copy(), cos, sin
        return cos, sin
