"""Did a change alter a sweep's results? Two results files compared record by record.

Records are matched by their identity ``(configuration key, episode)``; every field but the
per-line ``check`` and the sweep ``fingerprint`` (which differ between files by design) is
compared exactly (floats bit for bit, as JSON writes them; a NaN equals ``null``, as a file
stores it). Where
records differ, each configuration with a differing episode gets the paired difference
``B - A`` of each metric over its common episodes (95 % Student-t, as the report's
intervals), so a difference can be judged against the paired intervals.

    uas-sep compare results/paper.jsonl.gz /tmp/paper_new.jsonl
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from uas_sep_env.apps.evaluation.stats import PairedDifference, by_episode, paired_difference

from .store import read_results

__all__ = ["RecordComparison", "compare_records", "compare_results", "IGNORED_FIELDS", "METRICS"]

IGNORED_FIELDS: frozenset[str] = frozenset({"check", "fingerprint", "kind"})
"""Record fields not compared: the line's own digest, the file's sweep fingerprint and the
line kind (records fresh from :func:`~uas_sep_env.apps.experiments.runner.run_chunk` have none)."""

METRICS: tuple[str, ...] = ("nmac_count", "mean_min_separation_m", "completed_fraction", "mean_delay_s")
"""Metrics whose paired differences are given for each configuration with a differing record."""

Key = tuple[str, int]


@dataclass(frozen=True)
class RecordComparison:
    """Two sets of records compared by ``(configuration key, episode)``.

    Attributes:
        common: Records present in both.
        identical: Common records equal in every compared field.
        only_a, only_b: Keys present in one side only (sorted).
        differing: ``(key, fields that differ)`` of each common record that differs (sorted).
        paired: ``(configuration, metric) -> paired difference B - A`` over the
            configuration's common episodes, for each configuration with a differing record.
    """

    common: int
    identical: int
    only_a: tuple[Key, ...]
    only_b: tuple[Key, ...]
    differing: tuple[tuple[Key, tuple[str, ...]], ...]
    paired: Mapping[tuple[str, str], PairedDifference]

    @property
    def same(self) -> bool:
        """Both sides hold the same records, every field equal."""
        return not (self.only_a or self.only_b or self.differing)

    def field_counts(self) -> dict[str, int]:
        """How many differing records differ in each field."""
        return dict(Counter(f for _, fields in self.differing for f in fields))

    def significant(self) -> list[tuple[str, str, PairedDifference]]:
        """The paired differences whose 95 % interval excludes zero."""
        return [(c, m, d) for (c, m), d in sorted(self.paired.items())
                if d.n > 1 and not d.low <= 0.0 <= d.high]

    def describe(self, shown: int = 10) -> str:
        """A few lines for humans: counts, the fields that differ, the first differing
        records, and any configuration whose paired interval excludes zero."""
        lines = [f"{self.common} records in both: {self.identical} identical, {len(self.differing)} differ; "
                 f"{len(self.only_a)} only in A, {len(self.only_b)} only in B"]
        if self.differing:
            counts = ", ".join(f"{f} {n}" for f, n in sorted(self.field_counts().items()))
            lines.append(f"fields that differ (records): {counts}")
            lines.extend(f"  {c!r} episode {e}: {', '.join(fields)}" for (c, e), fields in self.differing[:shown])
            worst = self.significant()
            lines.append(f"configurations with a differing record: {len({c for (c, _), _ in self.differing})}; "
                         f"paired 95 % intervals of B - A excluding 0: {len(worst)}")
            lines.extend(f"  {c!r} {m}: {d.mean:+.4g} [{d.low:+.4g}, {d.high:+.4g}] (n={d.n})"
                         for c, m, d in worst[:shown])
        return "\n".join(lines)


def _keyed(records: Iterable[Mapping[str, Any]], side: str) -> dict[Key, Mapping[str, Any]]:
    out: dict[Key, Mapping[str, Any]] = {}
    for r in records:
        key = (str(r["config"]), int(r["episode"]))
        if key in out:
            raise ValueError(f"records {side} hold {key!r} twice")
        out[key] = r
    return out


def _missing(value: Any) -> bool:
    """NaN as a results file stores it (``null``) or as a fresh record holds it."""
    return value is None or (isinstance(value, float) and math.isnan(value))


def _fields_differing(a: Mapping[str, Any], b: Mapping[str, Any]) -> tuple[str, ...]:
    names = (set(a) | set(b)) - IGNORED_FIELDS
    return tuple(sorted(n for n in names if n not in a or n not in b
                        or not (a[n] == b[n] or (_missing(a[n]) and _missing(b[n])))))


def compare_records(a: Iterable[Mapping[str, Any]], b: Iterable[Mapping[str, Any]]) -> RecordComparison:
    """Compare two sets of sweep records (each with ``config`` and ``episode``).

    Raises:
        ValueError: a side holds the same ``(config, episode)`` twice.
    """
    ka, kb = _keyed(a, "A"), _keyed(b, "B")
    common = sorted(set(ka) & set(kb))
    differing = []
    for key in common:
        fields = _fields_differing(ka[key], kb[key])
        if fields:
            differing.append((key, fields))
    paired: dict[tuple[str, str], PairedDifference] = {}
    by_config: dict[str, tuple[list[Mapping[str, Any]], list[Mapping[str, Any]]]] = defaultdict(lambda: ([], []))
    for key in common:
        by_config[key[0]][0].append(ka[key])
        by_config[key[0]][1].append(kb[key])
    for config in sorted({c for (c, _), _ in differing}):
        ra, rb = by_config[config]
        for metric in METRICS:
            paired[(config, metric)] = paired_difference(by_episode(rb, metric), by_episode(ra, metric))
    return RecordComparison(len(common), len(common) - len(differing), tuple(sorted(set(ka) - set(kb))),
                            tuple(sorted(set(kb) - set(ka))), tuple(differing), paired)


def compare_results(a: str | Path, b: str | Path) -> RecordComparison:
    """:func:`compare_records` of two results files (``.jsonl`` or ``.jsonl.gz``; read
    with :func:`~uas_sep_env.apps.experiments.store.read_results`, which skips damaged lines)."""
    return compare_records(read_results(a)[1], read_results(b)[1])
