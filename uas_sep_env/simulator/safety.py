"""Safety truth: NMAC events counted once per encounter, per-pair minimum separation.

Separations are sampled at the 1 s step (as BlueSky-style discrete-time simulators do); a
pass that dips below 100 m only between two samples is not counted.
"""

from __future__ import annotations

import numpy as np
import torch

from uas_sep_env.constants import NMAC_DISTANCE_M
from uas_sep_env.simulator import safety_kernel
from uas_sep_env.simulator.host_state import HostBacked, host_arrays, set_host_array, set_host_arrays
from uas_sep_env.simulator.sensing import InRangePairs

__all__ = ["SafetyTracker", "NMACEvents"]


class NMACEvents:
    """NMACs that began in one step.

    Attributes:
        pairs: ``(P, 3)`` long rows ``(batch_row, i, j)`` with slot ``i < j``.
        per_aircraft: ``(B, N)`` bool, the aircraft is in an NMAC that began this step.
        count: ``(B, N)`` long, how many NMACs of the aircraft began this step (usually 0
            or 1; two intruders entering 100 m in the same second count 2).
    """

    pairs = HostBacked()
    per_aircraft = HostBacked()
    count = HostBacked()

    def __init__(self, pairs: torch.Tensor, per_aircraft: torch.Tensor,
                 count: torch.Tensor | None = None) -> None:
        self.pairs = pairs
        self.per_aircraft = per_aircraft
        self.count = per_aircraft.long() if count is None else count

    @classmethod
    def from_arrays(cls, pairs: np.ndarray, per_aircraft: np.ndarray, count: np.ndarray) -> NMACEvents:
        """Events from the fused kernel's CPU arrays; each becomes a tensor (sharing memory)
        on first read (:mod:`uas_sep_env.simulator.host_state`)."""
        events = cls.__new__(cls)
        set_host_arrays(events, {"pairs": pairs, "per_aircraft": per_aircraft, "count": count})
        return events

    def dense(self) -> torch.Tensor:
        """``(B, N, N)`` symmetric bool matrix of the pairs."""
        b, n = self.per_aircraft.shape
        out = torch.zeros(b, n, n, dtype=torch.bool, device=self.pairs.device)
        r, i, j = self.pairs.unbind(-1)
        out[r, i, j] = True
        out[r, j, i] = True
        return out


class SafetyTracker:
    """Per-pair safety state of a batch of episodes.

    An **NMAC** is counted when an active pair *enters* separation below
    :data:`~uas_sep_env.constants.NMAC_DISTANCE_M`; staying inside counts nothing more.
    An **encounter** is a pair that was ever within ``encounter_range_m`` (the sensing
    range) of each other; its minimum separation is the least true distance over the
    episode. ``mean_min_separation_m`` averages that over the episode's encounters.

    ``kernel="fused"`` runs the per-step update as one numba CPU kernel (equal results;
    resets and partial updates stay on the torch path). State is sparse where it can be: the
    pairs currently inside the NMAC distance are kept as flat codes ``(row * N + i) * N + j``;
    the per-pair minimum is a dense ``(B, N, N)`` squared distance updated only at in-range
    pairs.

    Attributes (``B`` episodes, ``N`` flight slots):
        min_separation_sq_m2: ``(B, N, N)`` least squared separation within encounter range
            so far (``inf`` for pairs never that close).
        nmac_count: ``(B,)`` NMACs so far this episode.
        nmac_per_aircraft: ``(B, N)`` NMACs each aircraft was part of.
    """

    # State the fused kernel reads and writes as NumPy arrays (uas_sep_env.simulator.host_state).
    _inside_codes = HostBacked()
    min_separation_sq_m2 = HostBacked()
    nmac_count = HostBacked()
    nmac_per_aircraft = HostBacked()

    def __init__(self, batch: int, n: int, encounter_range_m: float,
                 device: torch.device, dtype: torch.dtype, kernel: str = "torch") -> None:
        if kernel not in ("torch", "fused"):
            raise ValueError(f"kernel must be 'torch' or 'fused', got {kernel!r}")
        self.kernel = kernel
        self.n = n
        self.encounter_range_m = encounter_range_m
        self.min_separation_sq_m2 = torch.full((batch, n, n), float("inf"), dtype=dtype, device=device)
        self.nmac_count = torch.zeros(batch, dtype=torch.long, device=device)
        self.nmac_per_aircraft = torch.zeros(batch, n, dtype=torch.long, device=device)
        self._inside_codes = torch.zeros(0, dtype=torch.long, device=device)

    def reset(self, rows: torch.Tensor) -> None:
        """Clear the episodes selected by the ``(B,)`` bool mask ``rows``."""
        # index_fill_ on the row indices: a boolean-mask assignment would sweep all B x N x N.
        self.min_separation_sq_m2.index_fill_(0, torch.nonzero(rows).squeeze(-1), float("inf"))
        self.nmac_count[rows] = 0
        self.nmac_per_aircraft[rows] = 0
        row_of_code = self._inside_codes // (self.n * self.n)
        self._inside_codes = self._inside_codes[~rows[row_of_code]]

    def update(self, pairs: InRangePairs, rows: torch.Tensor | None = None,
               count: bool = True) -> NMACEvents:
        """Fold in one step's geometry.

        Args:
            pairs: The pairs within the encounter range (:func:`sensing.in_range_pairs`) of
                all rows, or of ``rows`` only.
            rows: ``(R,)`` long batch rows the pairs' ``row`` index (all rows if None).
            count: Whether pairs entering the NMAC distance count as NMACs (False when
                starting fresh episodes, where nobody can be in conflict).

        Returns:
            The NMACs that began.
        """
        if self.kernel == "fused" and rows is None and count:
            return self._update_fused(pairs)
        n = self.n
        si, sj = pairs.own_slot, pairs.intruder_slot
        r = pairs.row if rows is None else rows[pairs.row]
        sq = pairs.separation_sq_m2
        codes = (r * n + si) * n + sj
        self.min_separation_sq_m2.view(-1).scatter_reduce_(0, codes, sq, reduce="amin")
        inside_codes = codes[(sq < NMAC_DISTANCE_M * NMAC_DISTANCE_M) & (si < sj)]
        if count:
            began = ~torch.isin(inside_codes, self._inside_codes)
        else:
            began = torch.zeros_like(inside_codes, dtype=torch.bool)
        if rows is None:
            self._inside_codes = inside_codes
        else:  # rows were cleared by reset(); other rows keep their state
            self._inside_codes = torch.cat([self._inside_codes, inside_codes])
        per_aircraft = torch.zeros_like(self.nmac_per_aircraft, dtype=torch.bool)
        if not bool(began.any()):
            return NMACEvents(inside_codes.new_zeros((0, 3)), per_aircraft,
                              torch.zeros_like(self.nmac_per_aircraft))
        new_codes = inside_codes[began]
        pairs = torch.stack([new_codes // (n * n), (new_codes // n) % n, new_codes % n], dim=-1)
        per_aircraft[pairs[:, 0], pairs[:, 1]] = True
        per_aircraft[pairs[:, 0], pairs[:, 2]] = True
        ones = torch.ones_like(new_codes)
        count = torch.zeros_like(self.nmac_per_aircraft)
        count.index_put_((pairs[:, 0], pairs[:, 1]), ones, accumulate=True)
        count.index_put_((pairs[:, 0], pairs[:, 2]), ones, accumulate=True)
        self.nmac_count.index_add_(0, pairs[:, 0], ones)
        self.nmac_per_aircraft += count
        return NMACEvents(pairs, per_aircraft, count)

    def _update_fused(self, pairs: InRangePairs) -> NMACEvents:
        """:meth:`update` of every row as one numba kernel (:mod:`uas_sep_env.simulator.safety_kernel`)."""
        return self.update_arrays(pairs.row.numpy(), pairs.own_slot.numpy(), pairs.intruder_slot.numpy(),
                                  pairs.separation_sq_m2.numpy())[0]

    def update_arrays(self, row: np.ndarray, own_slot: np.ndarray, intruder_slot: np.ndarray,
                      separation_sq_m2: np.ndarray) -> tuple[NMACEvents, np.ndarray, np.ndarray]:
        """:meth:`update` of every row (counting NMACs) with the fused kernel, from the
        in-range pairs as ``(Q,)`` NumPy arrays (``kernel="fused"`` only). Returns the
        events and their ``per_aircraft`` and ``count`` tables as NumPy arrays."""
        if self.kernel != "fused":
            raise RuntimeError("update_arrays needs a SafetyTracker with kernel='fused'")
        inside, events, per_aircraft, count = safety_kernel.update_rows(
            row, own_slot, intruder_slot, separation_sq_m2,
            *host_arrays(self, ("_inside_codes", "min_separation_sq_m2", "nmac_count", "nmac_per_aircraft")))
        set_host_array(self, "_inside_codes", inside)
        return NMACEvents.from_arrays(events, per_aircraft, count), per_aircraft, count

    def mean_min_separation_m(self, rows: torch.Tensor | None = None) -> torch.Tensor:
        """``(B,)`` mean over encounters of their minimum separation (``(R,)`` for the ``(R,)``
        long batch rows ``rows``); NaN with no encounter."""
        table = self.min_separation_sq_m2 if rows is None else self.min_separation_sq_m2[rows]
        encountered = torch.isfinite(table)
        total = torch.where(encountered, table, 0.0).sqrt().sum((-2, -1))
        return total / encountered.sum((-2, -1))
