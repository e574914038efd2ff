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

from dataclasses import dataclass

import numpy as np

__all__ = ["SensingThreat"]


@dataclass(frozen=True, eq=False)
class SensingThreat:
    """The adversarial degradation of every observation row the sensing pass writes.

    Attributes:
        coefficients: ``(4, B)`` per batch row, in the simulator's dtype: ``2 d R kappa_p``
            (m), ``d R kappa_v`` (m/s), ``R kappa_p`` (m) and the ranking barrier's
            ``alpha_s`` (s), with ``d = +1`` hiding danger, ``-1`` showing it.
        hide: ``adversary == "hide_danger"`` (``sign(0)`` counts as ``+1`` then).
        source: The stage that asked for it (threats from different stages never match).
    """

    coefficients: np.ndarray
    hide: bool
    source: object

    def __post_init__(self) -> None:
        c = self.coefficients
        if not isinstance(c, np.ndarray) or c.ndim != 2 or c.shape[0] != 4:
            raise ValueError(f"coefficients must be a (4, B) array, got {getattr(c, 'shape', c)!r}")
        if c.dtype not in (np.float32, np.float64):
            raise TypeError(f"coefficients must be float32 or float64, got {c.dtype}")

    @property
    def num_rows(self) -> int:
        """``B``, the batch rows the coefficients cover."""
        return int(self.coefficients.shape[1])

    def rows(self, index: np.ndarray) -> np.ndarray:
        """The contiguous ``(4, R)`` coefficients of batch rows ``index`` (``(R,)`` int)."""
        return np.ascontiguousarray(self.coefficients[:, index])

    def matches(self, other: SensingThreat | None) -> bool:
        """Whether ``other`` writes the same rows (same stage, sign and coefficients)."""
        return (other is self) or (
            other is not None and other.source is self.source and other.hide == self.hide
            and other.coefficients.dtype == self.coefficients.dtype
            and np.array_equal(other.coefficients, self.coefficients))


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
