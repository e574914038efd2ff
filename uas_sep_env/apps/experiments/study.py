"""Studies: named lists of (policy, stage stack, scenario) settings flown on paired seeds.

The paper sweep (:mod:`.spec`, :mod:`.runner`) is one grid of one policy and one threat
model. The questions beyond the paper compare *across* policies, threat models, filters and
traffic densities; a :class:`Study` holds such a list of :class:`StudyConfig` s, each flown on
the same seeded episodes (episode ``k`` flies the traffic of seed ``seed + k``, so every
comparison is paired). :func:`run_study` runs the settings on ``workers`` processes through
the shared episode runner (:func:`uas_sep_env.apps.evaluation.evaluate`), appends one JSON line per
finished episode to a results file, and resumes: a setting whose episodes are all recorded
is skipped, a half-recorded one is run again and its old lines dropped. Every line carries
the study's fingerprint; a file of another study (or another version of it) is refused.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from uas_sep_env.files import json_safe
from uas_sep_env.stages.stack import StageStack

__all__ = ["StudyConfig", "Study", "run_study", "read_study", "StudyResultsError"]

logger = logging.getLogger(__name__)


class StudyResultsError(ValueError):
    """A results file that belongs to another study, or lines that do not parse."""


@dataclass(frozen=True)
class StudyConfig:
    """One setting of a study.

    Attributes:
        label: Unique name of the setting (the results' key).
        policy: A policy spec of :func:`uas_sep_env.baselines.registry.make_policy`.
        stack: The threat model and filter.
        scenario: A scenario spec: ``None`` (the default scenario), a shipped scenario's
            name (``"urban_canyons"``), a file path, or
            ``"default@F"`` -- the default scenario's routes with ``F`` flights in all over
            the same spawn window (traffic density).
        tags: Free key/value pairs copied into every record (for reports: e.g.
            ``{"density": 100}``).
    """

    label: str
    policy: str
    stack: StageStack = field(default_factory=StageStack)
    scenario: str | None = None
    tags: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        stack = asdict(self.stack)
        stack["bounds"] = self.stack.bounds.to_dict()
        return {"label": self.label, "policy": self.policy, "stack": stack, "scenario": self.scenario,
                "tags": dict(self.tags)}


@dataclass(frozen=True)
class Study:
    """Settings flown on the same seeded episodes.

    Attributes:
        name: The study's name (file-name safe).
        configs: The settings (unique labels).
        episodes: Episodes per setting.
        seed: Episode ``k`` flies the traffic of seed ``seed + k``.
        num_envs: Rows stepped together: settings that differ only in ``R`` / ``R_max``
            (same policy, scenario, threat model, filter and parameters) share one batch of
            at most this many rows (whole settings; one setting per batch if it has more
            episodes). The records do not depend on it.
    """

    name: str
    configs: tuple[StudyConfig, ...]
    episodes: int = 100
    seed: int = 0
    num_envs: int = 500

    def __post_init__(self) -> None:
        labels = [c.label for c in self.configs]
        if len(set(labels)) != len(labels):
            raise ValueError(f"study {self.name!r}: duplicate setting labels")
        if self.episodes < 1 or self.seed < 0 or self.seed + self.episodes > 2**32:
            raise ValueError(f"study {self.name!r}: episodes >= 1 and seeds in [0, 2**32) needed")

    def with_episodes(self, episodes: int) -> Study:
        return Study(self.name, self.configs, episodes, self.seed, self.num_envs)

    def fingerprint(self) -> str:
        """SHA-256 of the study's definition (settings, episodes, seed)."""
        data = {"name": self.name, "episodes": self.episodes, "seed": self.seed,
                "configs": [c.to_dict() for c in self.configs]}
        return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()


def resolve_study_scenario(spec: str | None) -> Any:
    """The scenario of a :attr:`StudyConfig.scenario` spec."""
    from uas_sep_env.scenario import SHIPPED_SCENARIOS, default_scenario, load_scenario, shipped_scenario

    if spec is None:
        return None
    if spec in SHIPPED_SCENARIOS:  # a scenario shipped with the package, by name
        return shipped_scenario(spec)
    if spec.startswith("default@"):
        from uas_sep_env.scenario_density import with_flights

        return with_flights(default_scenario(), int(spec.split("@", 1)[1]))
    return load_scenario(spec)


def setting_groups(configs: Sequence[StudyConfig], episodes: int, rows: int) -> list[tuple[StudyConfig, ...]]:
    """``configs`` in batches of settings with the same policy and scenario whose stacks differ
    only in ``R`` / ``R_max``, each batch at most ``max(rows // episodes, 1)`` settings."""
    from uas_sep_env.apps.evaluation.batched import batch_groups

    by_run: dict[tuple[str, str | None], list[StudyConfig]] = {}
    for config in configs:
        by_run.setdefault((config.policy, config.scenario), []).append(config)
    groups = []
    for members in by_run.values():
        groups += [tuple(members[i] for i in g) for g in batch_groups([c.stack for c in members], episodes, rows)]
    order = {c.label: i for i, c in enumerate(configs)}
    return sorted(groups, key=lambda g: order[g[0].label])


def _run_group(study: Study, configs: Sequence[StudyConfig], threads: int
               ) -> tuple[list[tuple[StudyConfig, list[dict[str, Any]]]], float]:
    """Fly settings that differ only in intensities as one batch (in a worker process)."""
    import torch

    from uas_sep_env.adapters.envs._build import make_airspace
    from uas_sep_env.apps.evaluation.batched import fly_stacks
    from uas_sep_env.baselines.registry import make_policy

    torch.set_num_threads(threads)
    start = time.perf_counter()
    head = configs[0]
    scenario = resolve_study_scenario(head.scenario)
    layout = make_airspace(scenario, 1, 750.0, 8, None, "cpu").layout
    policy = make_policy(head.policy, layout, seed=study.seed)
    flown = fly_stacks(policy, [c.stack for c in configs], study.episodes, study.seed, scenario=scenario)
    out = []
    for config, episodes in zip(configs, flown, strict=True):
        records = []
        for k, episode in enumerate(episodes):
            record = {"config": config.label, "episode": k, "policy": config.policy, "setting": config.stack.label(),
                      "threat": config.stack.threat, "R": config.stack.R, "filter": config.stack.filter,
                      "R_max": config.stack.R_max, "scenario": config.scenario, **config.tags, **asdict(episode)}
            record["throughput_per_h"] = (3600.0 * episode.flights_completed / episode.time_s
                                          if episode.time_s > 0 else math.nan)
            records.append(record)
        out.append((config, records))
    return out, time.perf_counter() - start


def read_study(path: str | Path, study: Study | None = None) -> dict[str, list[dict[str, Any]]]:
    """``label -> records`` of a results file (complete settings only when ``study`` is
    given: a setting with fewer than ``study.episodes`` records is left out).

    Raises:
        StudyResultsError: a line that does not parse, or written by another study.
    """
    path = Path(path)
    out: dict[str, list[dict[str, Any]]] = {}
    if not path.exists():
        return out
    expected = study.fingerprint() if study is not None else None
    if path.suffix == ".gz":  # an archived results file
        import gzip

        text = gzip.decompress(path.read_bytes()).decode()
    else:
        text = path.read_text()
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as exc:
            raise StudyResultsError(f"{path}:{number}: not a JSON line ({exc})") from exc
        if expected is not None and record.get("study_fingerprint") != expected:
            raise StudyResultsError(f"{path}:{number}: written by another study (or another version of "
                                    f"{study.name!r}); use another results file or delete this one")
        out.setdefault(record["config"], []).append(record)
    if study is not None:
        out = {k: sorted(v, key=lambda r: r["episode"]) for k, v in out.items()
               if len({r["episode"] for r in v}) >= study.episodes}
    return out


def run_study(study: Study, results: str | Path, *, workers: int = 2, threads: int = 1,
              progress: Callable[[str], None] | None = None, only: Sequence[str] | None = None) -> Path:
    """Run the settings not yet recorded in ``results`` (see the module docstring).

    Args:
        study: The study.
        results: The JSON-lines results file (created; resumed when it exists).
        workers: Processes (each runs whole settings, ``threads`` torch threads).
        progress: Receives one line per finished setting.
        only: Run only these labels.
    """
    results = Path(results)
    results.parent.mkdir(parents=True, exist_ok=True)
    done = read_study(results, study)
    todo = [c for c in study.configs if c.label not in done and (only is None or c.label in only)]
    fingerprint = study.fingerprint()
    if results.exists():  # drop the lines of half-recorded settings (they run again)
        keep = [line for line in results.read_text().splitlines()
                if line.strip() and json.loads(line)["config"] in done]
        tmp = results.with_suffix(results.suffix + ".tmp")
        tmp.write_text("".join(k + "\n" for k in keep))
        os.replace(tmp, results)
    if progress is not None:
        progress(f"study {study.name!r}: {len(study.configs)} settings x {study.episodes} episodes; "
                 f"{len(done)} recorded, {len(todo)} to run on {workers} worker(s)")

    def write(records: list[dict[str, Any]]) -> None:
        with results.open("a") as fh:
            for record in records:
                fh.write(json.dumps(json_safe({**record, "study_fingerprint": fingerprint}), allow_nan=False) + "\n")
            fh.flush()
            os.fsync(fh.fileno())

    groups = setting_groups(todo, study.episodes, study.num_envs)

    def finish(results_of_group: list[tuple[StudyConfig, list[dict[str, Any]]]], wall: float) -> None:
        for config, records in results_of_group:
            write(records)
            if progress is not None:
                progress(_line(config, records, wall / len(results_of_group)))

    if workers <= 1:
        for group in groups:
            finish(*_run_group(study, group, threads))
        return results
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        pending = {pool.submit(_run_group, study, g, threads) for g in groups}
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                finish(*future.result())
    return results


def _line(config: StudyConfig, records: list[dict[str, Any]], wall: float) -> str:
    nmac = [r["nmac_count"] for r in records]
    mean = sum(nmac) / len(nmac)
    return f"  {config.label:55s} NMAC/episode {mean:7.2f}  ({wall:.0f} s)"
