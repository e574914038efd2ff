"""Safety filters applied by the simulator's sensing pass, after its threat, while it writes the rows.

A post-hoc filter after a degradation reads back every kept intruder slot the sensing pass
just wrote (by then out of the cache), gathers the pairs and, for the observation filter,
writes the rows again: inside a ``B = 256`` step that costs more than the degradation itself.
The paper's worst case (:mod:`uas_sep_env.filters.worst_case`, ``solver="paper"``) and the CBF
slack (:mod:`uas_sep_env.filters.cbf`) are per-owner computations over the owner's kept
slots, so the fused sensing kernel (:mod:`uas_sep_env.simulator.sensing_kernel`) can run them right
after it writes an owner's row, while the row is in L1: the observation filter writes ``o*``
over it, the CBF filter leaves its per-code slack and least barrier.

A :class:`SensingFilter` carries what one such filter needs: its per-batch-row coefficients,
prepared exactly as the post-hoc kernels prepare them, so the rows, slacks and barriers are the
post-hoc stages' bit for bit (``tests/stages/test_in_sensing_filters.py``). A
:class:`SensingPlan` is what a sensing pass applies: a threat (or the truth) and then a chain
of filters in order, each on the rows as the previous left them, as the stages of an adapter
stack apply them.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from uas_sep_env.constants import MAX_SPEED_MPS, MIN_SPEED_MPS, SPEED_STEP_MPS, STEP_S
from uas_sep_env.simulator.sensing_threat import AircraftThreat, RowCoefficients, SensingThreat

__all__ = ["FILTER_KINDS", "SensingFilter", "PlanSettings", "CertificateSettings", "PLAN_COLUMNS", "SensingPlan"]

FILTER_KINDS: dict[str, int] = {"observation": 1, "action": 2, "predictive": 3, "certified": 4}
"""The sensing kernel's code of each filter kind: ``"observation"`` writes the worst-case
observation ``o*``; ``"action"`` assesses the three action codes (CBF slack);
``"predictive"`` keeps each kept pair's worst case and, once whole rows hold ~1k of them, assesses the
three codes by their backup plans' closest approach (the predictive filter's slack,
:func:`uas_sep_env.filters.plan_kernel.predictive_rows`); ``"certified"`` keeps each kept
pair as the row shows it with its error radii and, the same way, bounds the three
codes' plans over the uncertainty set (the certified filter's slack,
:func:`uas_sep_env.filters.plan_kernel.certified_rows`)."""

COEFFICIENTS = ("2 R_max kappa_p", "R_max kappa_v", "alpha_s", "2 dt + alpha_s", "alpha_s dt",
                "dt^2 + alpha_s dt", "1 - gamma")
"""The rows of :attr:`SensingFilter.rates` (m, m/s, s, s, s^2, s^2, 1): the paper worst case's
box half-width and speed bound and barrier weight, then the CBF slack's terms and decay. A
certified filter's form has ``R_max`` itself in its first row (and zeros below): its error
radii are computed from it in float64, per pair."""

PLAN_COLUMNS = ("horizon_s", "separation_m", "best_backup", "kappa_pos_m", "kappa_speed_mps",
                "intruder_change_mps")
"""The columns of the kernel's float64 plan table, one row per filter (:meth:`PlanSettings.row`,
:meth:`CertificateSettings.row`; zeros where a kind has no such setting)."""


@dataclass(frozen=True, eq=False)
class SensingFilter(RowCoefficients):
    """A safety filter the sensing pass applies to each owner's row after the threat.

    Attributes:
        kind: ``"observation"``, ``"action"``, ``"predictive"`` or ``"certified"`` (:data:`FILTER_KINDS`).
        rates: ``(7, B)`` per batch row in the simulator's dtype, the coefficients of
            :data:`COEFFICIENTS` (observation and predictive filters leave the last four unused).
        source: The stage that asked for it (filters from different stages never match).
        plans: A predictive filter's backup plans (:class:`PlanSettings`) or a certified
            filter's certificate (:class:`CertificateSettings`).
    """

    kind: str
    rates: np.ndarray
    source: object
    plans: PlanSettings | CertificateSettings | None = None

    def __post_init__(self) -> None:
        if self.kind not in FILTER_KINDS:
            raise ValueError(f"kind must be one of {tuple(FILTER_KINDS)}, got {self.kind!r}")
        if (self.kind == "predictive") != isinstance(self.plans, PlanSettings):
            raise ValueError("a predictive filter, and only one, needs its plans (PlanSettings)")
        if (self.kind == "certified") != isinstance(self.plans, CertificateSettings):
            raise ValueError("a certified filter, and only one, needs its certificate (CertificateSettings)")
        r = self.rates
        if not isinstance(r, np.ndarray) or r.ndim != 2 or r.shape[0] != len(COEFFICIENTS):
            raise ValueError(f"rates must be a ({len(COEFFICIENTS)}, B) array, got {getattr(r, 'shape', r)!r}")
        if r.dtype not in (np.float32, np.float64):
            raise TypeError(f"rates must be float32 or float64, got {r.dtype}")

    def matches(self, other: SensingFilter) -> bool:
        """Whether ``other`` computes the same (same stage, kind, coefficients and plans)."""
        return other is self or (other.source is self.source and other.kind == self.kind
                                 and other.plans == self.plans and other.dtype == self.dtype
                                 and np.array_equal(other.rates, self.rates))


@dataclass(frozen=True)
class PlanSettings:
    """A predictive filter's backup plans, as the sensing pass's plan kernel reads them.

    Attributes:
        horizon_s: Horizon ``H`` in whole steps (>= 1).
        separation_m: Required closest approach (m, > 0).
        best_backup: The best of the three backups after the first step (``False``: the
            first code held).
    """

    horizon_s: int
    separation_m: float
    best_backup: bool

    def __post_init__(self) -> None:
        if isinstance(self.horizon_s, bool) or not isinstance(self.horizon_s, int) or self.horizon_s < 1:
            raise ValueError(f"horizon_s must be an int >= 1, got {self.horizon_s!r}")
        if not self.separation_m > 0:
            raise ValueError(f"separation_m must be > 0, got {self.separation_m!r}")

    def row(self) -> tuple[float, ...]:
        """The settings as one float64 row of the kernel's plan table (:data:`PLAN_COLUMNS`)."""
        return float(self.horizon_s), float(self.separation_m), float(self.best_backup), 0.0, 0.0, 0.0


@dataclass(frozen=True)
class CertificateSettings:
    """A certified filter's certificate, as the sensing pass's plan kernel reads it
    (:func:`uas_sep_env.filters.certified.plan_errors` gives the same error radii).

    Attributes:
        horizon_s: Horizon ``H`` in whole steps (>= 1).
        separation_m: Separation to certify (m, > 0).
        kappa_pos_m, kappa_speed_mps: The degradation bounds ``kappa`` (m, m/s, >= 0).
        intruder_change_mps: Widening of the intruder's speed interval (m/s, >= 0; one action
            for ``intruder_model="one_change"``).
    """

    horizon_s: int
    separation_m: float
    kappa_pos_m: float
    kappa_speed_mps: float
    intruder_change_mps: float

    def __post_init__(self) -> None:
        PlanSettings(self.horizon_s, self.separation_m, True)  # the same checks
        for name in ("kappa_pos_m", "kappa_speed_mps", "intruder_change_mps"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")

    def row(self) -> tuple[float, ...]:
        """The settings as one float64 row of the kernel's plan table (:data:`PLAN_COLUMNS`)."""
        return (float(self.horizon_s), float(self.separation_m), 0.0, float(self.kappa_pos_m),
                float(self.kappa_speed_mps), float(self.intruder_change_mps))


@dataclass(frozen=True, eq=False)
class SensingPlan:
    """What a sensing pass applies to the rows it writes: ``threat`` (``None``: the truth),
    then ``filters`` in order.

    Raises:
        ValueError: nothing to apply, or parts for different numbers of rows or dtypes.
    """

    threat: SensingThreat | AircraftThreat | None
    filters: tuple[SensingFilter, ...] = ()

    def __post_init__(self) -> None:
        parts = ([] if self.threat is None else [self.threat]) + list(self.filters)
        if not parts:
            raise ValueError("a sensing plan needs a threat or a filter")
        if len({(p.num_rows, p.dtype) for p in parts}) != 1:
            raise ValueError("the parts of a sensing plan must cover the same rows in one dtype")

    @property
    def num_rows(self) -> int:
        return (self.threat or self.filters[0]).num_rows

    @property
    def dtype(self) -> np.dtype:
        return (self.threat or self.filters[0]).dtype

    def matches(self, other: SensingPlan | None) -> bool:
        """Whether ``other`` writes the same rows and assessments."""
        if other is self:
            return True
        if other is None or len(other.filters) != len(self.filters):
            return False
        if (self.threat is None) != (other.threat is None):
            return False
        if self.threat is not None and not self.threat.matches(other.threat):
            return False
        return all(a.matches(b) for a, b in zip(self.filters, other.filters, strict=True))

    def kernel_filters(self, index: np.ndarray | None
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        """``(kind, rates (S, 7, R), law, plans (S, 6))`` for the batch rows ``index`` (all if
        ``None``), as :func:`uas_sep_env.simulator.sensing_kernel.sense_rows` takes them (``None``
        without filters)."""
        if not self.filters:
            return None
        kind, rates, law, plans = self._stacked
        return kind, rates if index is None else np.ascontiguousarray(rates[:, :, index]), law, plans

    @functools.cached_property
    def _stacked(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The filters as contiguous kernel arrays, built once per plan."""
        kind = np.array([FILTER_KINDS[f.kind] for f in self.filters], np.int64)
        width = len(PLAN_COLUMNS)
        plans = np.array([f.plans.row() if f.plans is not None else (0.0,) * width for f in self.filters],
                         np.float64).reshape(len(self.filters), width)
        return kind, np.ascontiguousarray(np.stack([f.rates for f in self.filters])), _law(self.dtype), plans


@functools.lru_cache(maxsize=8)
def _law(dtype: np.dtype) -> np.ndarray:
    """``(-2.57, 0, 2.57, 7.5, 36, dt)`` in ``dtype``, as the post-hoc CBF kernel rounds them."""
    law = np.array([-SPEED_STEP_MPS, 0.0, SPEED_STEP_MPS, MIN_SPEED_MPS, MAX_SPEED_MPS, STEP_S])
    out = law.astype(dtype)
    out.flags.writeable = False
    return out
