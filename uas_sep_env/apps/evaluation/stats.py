"""Summary and paired statistics over per-episode records.

Every configuration flies the same traffic for the same episode index (paired seeds), so
a difference between two configurations is estimated from per-episode differences
``d_k = x_k(A) - x_k(B)`` over the episodes both have: its mean, standard error and a
Student-t confidence interval. That interval is much narrower than the one from two
independent means, because the traffic's variance cancels.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Estimate", "PairedDifference", "PairedRatio", "estimate", "paired_difference", "paired_ratio",
           "student_t_quantile", "by_episode", "mean_over", "finite_values", "mean_ci", "nmac_by_episode"]


def _t_two_sided(t: float, df: int) -> float:
    """``P(|T| <= t)`` for Student's t with integer ``df`` (Abramowitz & Stegun 26.7.3-4)."""
    theta = math.atan(t / math.sqrt(df))
    c2, s = math.cos(theta) ** 2, math.sin(theta)
    if df % 2:
        term, total = 1.0, 1.0 if df > 1 else 0.0
        for k in range(1, (df - 1) // 2):
            term *= c2 * (2 * k) / (2 * k + 1)
            total += term
        return 2 / math.pi * (theta + (s * math.cos(theta) * total if df > 1 else 0.0))
    term = total = 1.0
    for k in range(1, df // 2):
        term *= c2 * (2 * k - 1) / (2 * k)
        total += term
    return s * total


def student_t_quantile(p: float, df: int) -> float:
    """Quantile ``t_p`` of Student's t with ``df`` degrees of freedom (no SciPy needed):
    bisection on the exact CDF for integer ``df`` (to 1e-10)."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"p must be in (0, 1), got {p}")
    if isinstance(df, bool) or not isinstance(df, int) or df < 1:
        raise ValueError(f"df must be an int >= 1, got {df!r}")
    if p == 0.5:
        return 0.0
    target = abs(2 * p - 1)  # P(|T| <= t) for the upper quantile
    low, high = 0.0, 1.0
    while _t_two_sided(high, df) < target:
        high *= 2
    for _ in range(200):
        mid = 0.5 * (low + high)
        if _t_two_sided(mid, df) < target:
            low = mid
        else:
            high = mid
        if high - low < 1e-10:
            break
    t = 0.5 * (low + high)
    return t if p > 0.5 else -t


@dataclass(frozen=True)
class Estimate:
    """Mean of a metric over episodes.

    Attributes:
        mean: Sample mean (NaN without data).
        se: Standard error ``s / sqrt(n)`` (NaN for n < 2).
        n: Episodes with a finite value.
    """

    mean: float
    se: float
    n: int


@dataclass(frozen=True)
class PairedDifference:
    """``A - B`` over the episodes both configurations have.

    Attributes:
        mean: Mean per-episode difference.
        se: Its standard error.
        low, high: Two-sided confidence interval (``level``) from Student's t.
        n: Paired episodes.
        level: Confidence level, e.g. 0.95.
        mean_a, mean_b: The two means over the same paired episodes.
    """

    mean: float
    se: float
    low: float
    high: float
    n: int
    level: float
    mean_a: float
    mean_b: float

    @property
    def text(self) -> str:
        """``"+0.12 [+0.03, +0.21]"``: the mean and its interval, as the study tables print it."""
        return f"{self.mean:+.2f} [{self.low:+.2f}, {self.high:+.2f}]"

    @property
    def relative(self) -> float:
        """``(A - B) / B`` (NaN when ``B`` is 0)."""
        return self.mean / self.mean_b if self.mean_b else math.nan


def estimate(values: Iterable[Any]) -> Estimate:
    """Mean, standard error and count of the finite values (``None``/NaN skipped)."""
    x = np.array([math.nan if v is None else float(v) for v in values], dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return Estimate(math.nan, math.nan, 0)
    se = float(x.std(ddof=1) / math.sqrt(x.size)) if x.size > 1 else math.nan
    return Estimate(float(x.mean()), se, int(x.size))


def by_episode(records: Iterable[Mapping[str, Any]], metric: str) -> dict[int, float]:
    """``episode -> metric`` of one configuration's records (non-finite values dropped)."""
    out = {}
    for r in records:
        v = r.get(metric)
        if v is not None and math.isfinite(float(v)):
            out[int(r["episode"])] = float(v)
    return out


def _paired_values(a: Mapping[int, float], b: Mapping[int, float], level: float) -> tuple[np.ndarray, np.ndarray]:
    """The float64 values of ``a`` and ``b`` over their common episodes, in episode order
    (``level`` checked)."""
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    common = sorted(set(a) & set(b))
    return (np.array([a[k] for k in common], dtype=np.float64),
            np.array([b[k] for k in common], dtype=np.float64))


def paired_difference(a: Mapping[int, float], b: Mapping[int, float], level: float = 0.95) -> PairedDifference:
    """Paired difference ``A - B`` of two ``episode -> value`` maps over their common episodes.

    Args:
        a, b: Per-episode values (e.g. from :func:`by_episode`, or averages over several
            configurations per episode).
        level: Confidence level in (0, 1).
    """
    xa, xb = _paired_values(a, b, level)
    n = len(xa)
    if n == 0:
        nan = math.nan
        return PairedDifference(nan, nan, nan, nan, 0, level, nan, nan)
    d = xa - xb
    mean = float(d.mean())
    if n > 1:
        se = float(d.std(ddof=1) / math.sqrt(n))
        half = student_t_quantile(0.5 + level / 2, n - 1) * se
    else:
        se = half = math.nan
    return PairedDifference(mean, se, mean - half, mean + half, n, level, float(xa.mean()), float(xb.mean()))


@dataclass(frozen=True)
class PairedRatio:
    """``mean(A) / mean(B)`` over the episodes both configurations have, e.g. the share of
    unfiltered NMACs a filter leaves.

    Attributes:
        ratio: ``mean_a / mean_b``.
        se: Its delta-method standard error (paired: ``std(a - ratio b) / (mean_b sqrt(n))``).
        low, high: ``ratio -+ t se`` (Student's t, ``n - 1`` degrees of freedom, ``level``).
        n, level, mean_a, mean_b: As :class:`PairedDifference`.
    """

    ratio: float
    se: float
    low: float
    high: float
    n: int
    level: float
    mean_a: float
    mean_b: float


def paired_ratio(a: Mapping[int, float], b: Mapping[int, float], level: float = 0.95) -> PairedRatio:
    """The ratio of the means of two ``episode -> value`` maps over their common episodes and
    its delta-method interval: ``r = mean(a) / mean(b)`` is linearised per episode as ``(a_k
    - r b_k) / mean(b)``, whose Student-t interval is the ratio's. Unlike the paired
    difference divided by ``mean(b)``, this keeps only ``r^2`` of ``b``'s variance, which
    matters when the ratio is far from 1 (a filter that leaves 3 % of the NMACs). NaN where
    ``mean(b)`` is 0."""
    xa, xb = _paired_values(a, b, level)
    n = len(xa)
    if n == 0 or xb.mean() == 0:
        nan = math.nan
        return PairedRatio(nan, nan, nan, nan, n, level, float(xa.mean()) if n else nan,
                           float(xb.mean()) if n else nan)
    ratio = float(xa.mean() / xb.mean())
    if n > 1:
        se = float((xa - ratio * xb).std(ddof=1) / (xb.mean() * math.sqrt(n)))
        half = student_t_quantile(0.5 + level / 2, n - 1) * se
    else:
        se = half = math.nan
    return PairedRatio(ratio, se, ratio - half, ratio + half, n, level, float(xa.mean()), float(xb.mean()))


def mean_over(maps: Sequence[Mapping[int, float]]) -> dict[int, float]:
    """Per-episode mean over several configurations (episodes present in all of them)."""
    if not maps:
        return {}
    common = set(maps[0])
    for m in maps[1:]:
        common &= set(m)
    return {k: float(np.mean([m[k] for m in maps])) for k in sorted(common)}


def finite_values(records: Iterable[Mapping[str, Any]], metric: str) -> list[float]:
    """The finite values of ``metric`` over ``records`` (missing and non-finite ones dropped)."""
    out = []
    for r in records:
        v = r.get(metric)
        if v is not None and math.isfinite(float(v)):
            out.append(float(v))
    return out


def mean_ci(values: Sequence[float], level: float = 0.95) -> tuple[float, float]:
    """Mean and the half-width of its two-sided Student-t interval (NaN, NaN when empty;
    NaN half-width for a single value)."""
    if not values:
        return math.nan, math.nan
    e = estimate(values)
    return e.mean, student_t_quantile(0.5 + level / 2, e.n - 1) * e.se if e.n > 1 else math.nan


def nmac_by_episode(records: Iterable[Mapping[str, Any]]) -> dict[int, float]:
    """``episode -> NMAC count`` of one setting's records."""
    return by_episode(records, "nmac_count")
