"""A threat model applied by the simulator's sensing pass while it writes the rows.

A post-hoc threat stage reads back every intruder slot the sensing pass has just written,
gathers the pairs, takes ``cos``/``sin`` of both headings and writes the rows again: inside a
``B = 256`` step that is ~0.7 ms, most of it memory traffic on rows that left the cache. The
fused sensing kernel (:mod:`uas_sep_env.simulator.sensing_kernel`) can instead write each kept slot
already degraded, while the pair is in registers. A stage declares such a *form* with
``Stage.sensing_threat(num_rows, dtype)``, and the simulator's plan
(:class:`~uas_sep_env.stages.plan.StagePlan`, :mod:`uas_sep_env.stages._forms`) picks it up
when it compiles, for a threat first in its stack:

* :class:`SensingThreat`, the three degradation models (adversarial, R-contamination,
  uniform): stateless, reading nothing but the truth the pass holds, their random draws from
  counter-based streams of the episode key and the step; per-batch-row coefficients prepared
  exactly as the post-hoc kernel prepares them;
* :class:`AircraftThreat`, the per-aircraft models (:mod:`uas_sep_env.stages.threats._aircraft`):
  before each pass the stage advances its state once to the pass's step (or restarts the rows
  the pass restarts) and hands the pass a named record of per-aircraft errors
  (:class:`~uas_sep_env.simulator.aircraft_kernel.AircraftErrors`).

Either way the rows equal the post-hoc stage's bit for bit (``tests/stages/test_sensing_pass.py``,
``tests/stages/test_aircraft_in_pass.py``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from uas_sep_env.simulator.aircraft_kernel import AircraftErrors

__all__ = ["RowCoefficients", "SensingThreat", "AircraftThreat", "HeadingDirections"]


class RowCoefficients:
    """What a sensing form's ``rates`` ``(k, B)`` array (one column per batch row) tells."""

    rates: np.ndarray

    @property
    def num_rows(self) -> int:
        """``B``, the batch rows the form covers."""
        return int(self.rates.shape[1])

    @property
    def dtype(self) -> np.dtype:
        return self.rates.dtype


@dataclass(frozen=True, eq=False)
class SensingThreat(RowCoefficients):
    """A threat model the sensing pass applies to every observation row it writes.

    Attributes:
        model: ``"adversarial"``, ``"contamination"`` or ``"uniform"`` (the stages of
            :mod:`uas_sep_env.stages.threats` of those names).
        rates: Per batch row, in the simulator's dtype: adversarial ``(3, B)`` ``2 d R
            kappa_p`` (m), ``d R kappa_v`` (m/s), ``R kappa_p`` (m), with ``d = +1`` hiding
            danger and ``-1`` showing it; contamination ``(1, B)`` ``R``; uniform ``(2, B)``
            ``R kappa_p`` (m), ``R kappa_v`` (m/s).
        hide: ``adversary == "hide_danger"`` (``sign(0)`` counts as ``+1`` then).
        source: The stage that asked for it (threats from different stages never match).
        alpha: ``(B,)`` the ranking barrier's ``alpha_s`` (s) (adversarial, contamination).
        salt: The stage's stream salt (random models): draws come from
            ``hash(hash(episode key, salt), step)``, as the stage's own.
        kappa: ``(kappa_p, kappa_v)`` (m, m/s) of the contamination model (a hit row is
            degraded at intensity 1).
    """

    model: str
    rates: np.ndarray
    hide: bool
    source: object
    alpha: np.ndarray | None = None
    salt: int | None = None
    kappa: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if self.model not in _ROWS:
            raise ValueError(f"model must be one of {tuple(_ROWS)}, got {self.model!r}")
        r = self.rates
        if not isinstance(r, np.ndarray) or r.ndim != 2 or r.shape[0] != _ROWS[self.model]:
            raise ValueError(f"rates of the {self.model} model must be a ({_ROWS[self.model]}, B) array, got "
                             f"{getattr(r, 'shape', r)!r}")
        if r.dtype not in (np.float32, np.float64):
            raise TypeError(f"rates must be float32 or float64, got {r.dtype}")
        needs_alpha = self.model != "uniform"
        if needs_alpha != (self.alpha is not None):
            raise ValueError(f"alpha is {'required' if needs_alpha else 'unused'} for the {self.model} model")
        if self.alpha is not None and (self.alpha.shape != (r.shape[1],) or self.alpha.dtype != r.dtype):
            raise ValueError(f"alpha must be a ({r.shape[1]},) {r.dtype} array, got {self.alpha.shape} "
                             f"{self.alpha.dtype}")
        if (self.model == "adversarial") != (self.salt is None):
            raise ValueError(f"salt is {'unused' if self.model == 'adversarial' else 'required'} for the "
                             f"{self.model} model")

    def matches(self, other: SensingThreat | None) -> bool:
        """Whether ``other`` writes the same rows (same stage, model and parameters)."""
        if other is self:
            return True
        return (other is not None and other.source is self.source and other.model == self.model
                and other.hide == self.hide and other.salt == self.salt and other.kappa == self.kappa
                and other.dtype == self.dtype and np.array_equal(other.rates, self.rates)
                and (self.alpha is None or np.array_equal(other.alpha, self.alpha)))

    def kernel_arguments(self, index: np.ndarray | None, stream_base: Callable[[int], np.ndarray]
                         ) -> tuple[int, np.ndarray, np.ndarray, tuple[float, float], np.ndarray]:
        """``(mode, rates, draw_base, kappa, alpha)`` for the batch rows ``index`` (all if
        ``None``), as :func:`uas_sep_env.simulator.sensing_kernel.sense_rows` takes them;
        ``stream_base(salt)`` gives those rows' ``(R,)`` int64 ``hash(hash(episode key,
        salt), step)`` (called for the random models, while sensing: the step is the one the
        rows are written for)."""
        rates = self.rates if index is None else np.ascontiguousarray(self.rates[:, index])
        alpha = _NO_ALPHA[self.dtype] if self.alpha is None else (self.alpha if index is None else self.alpha[index])
        base = _NO_DRAWS if self.salt is None else stream_base(self.salt)
        return _MODES[self.model], rates, base, self.kappa, alpha


@dataclass(frozen=True, eq=False)
class AircraftThreat:
    """The kernel form of a per-aircraft threat model (:mod:`uas_sep_env.stages.threats._aircraft`):
    before each sensing pass the stage advances its state once (or restarts it for the rows
    the pass restarts) and hands the pass its per-aircraft errors, a named record
    (:class:`~uas_sep_env.simulator.aircraft_kernel.AircraftErrors`) that the kernel applies as it
    writes each pair (``rel_ij = rel~_ij + (e_j - e_i)``, each aircraft's shown velocity in
    its own row and every observer's slot for it).

    Attributes:
        source: The stage that declared it.
        num_rows: ``B``, the batch rows it covers.
        dtype: The rows' dtype.
        errors: ``errors(airspace, index, restarting)``: the record for the batch rows
            ``index`` (all if ``None``) of ``airspace`` at its current step, after the stage's
            state of those rows advanced to it (``restarting``: the pass starts their episodes,
            so their state restarts instead). Called once per pass, before it.
    """

    model: ClassVar[str] = "aircraft"
    source: object
    num_rows: int
    dtype: np.dtype
    errors: Callable[[Any, np.ndarray | None, bool], AircraftErrors]

    def matches(self, other: object) -> bool:
        """The same form (a stage's form is one object, its parameters read every pass)."""
        return other is self


_ROWS = {"adversarial": 3, "contamination": 1, "uniform": 2}
_MODES = {"adversarial": 1, "contamination": 2, "uniform": 3}
"""The sensing kernel's ``mode`` of each model (0: the truth)."""
_NO_DRAWS = np.zeros(0, np.int64)
_NO_ALPHA = {np.dtype(np.float32): np.zeros(0, np.float32), np.dtype(np.float64): np.zeros(0, np.float64)}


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
