"""Checkpoint selection: a cheap periodic screen, then a confirmation of the best candidates.

**The rule.** Every ``eval_every`` iterations the deterministic policy is *screened* on
``eval_episodes`` episodes of the evaluation scenario (seeds ``eval_seed``+, 1 000 000 by
default) under each condition: nominal observations, and, when training under degradation,
the paper's deterministic adversary ``GNSSDegradationTransform(R, model="adversarial")``
at each ``R`` of ``selection_r`` (default 1.0 and 0.5). Each screen gets the
:func:`selection_score`; the ``confirm_candidates`` best-screened checkpoints are kept
(``candidates/iter_NNNNNN.pt``). At the end of the run those candidates and the last
checkpoint are *confirmed*: each is re-evaluated on ``confirm_episodes`` (default 100)
validation episodes (seeds ``confirm_seed``+, 2 000 000 by default; disjoint from the
screen seeds and from the benchmark seeds 0-99) under the same conditions, and the lowest
confirmed score becomes ``best.pt``. The screen only shortlists; with 10-20 episodes its
NMAC estimate has a standard error of the same size as the differences between good
checkpoints, which is why it never picks the shipped checkpoint on its own.

Score (lower is better), from the per-condition summaries::

    NMAC_nominal + w * mean_R NMAC_R
        + 100 * max(0, 0.99 - min_c completed_c) + 10 * max(0, max_c delay_c - 0.10)

with NMAC in events per episode, ``w = selection_degraded_weight`` (default 0.01: a drop
of 10 NMAC/episode at R = 1 is worth 0.05 NMAC/episode nominal, the ratio of the two
targets), and the completion and delay constraints applied to the worst condition.
Without degraded conditions (nominal training) it is the nominal NMAC plus the same
constraint terms.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from uas_sep_env.apps.evaluation import evaluate
from uas_sep_env.apps.training.run_files import iteration_checkpoint
from uas_sep_env.scenario import Scenario

__all__ = [
    "COMPLETION_TARGET",
    "DELAY_TARGET",
    "NOMINAL",
    "Candidate",
    "CandidatePool",
    "condition_name",
    "evaluate_conditions",
    "selection_score",
]

COMPLETION_TARGET = 0.99
"""Fraction of flights that must arrive (the issue's target)."""

DELAY_TARGET = 0.10
"""Largest acceptable mean delay, as a fraction of the nominal flight time."""

NOMINAL = "nominal"
"""Name of the condition without degradation."""

Summary = Mapping[str, Sequence[float]]
"""``metric -> (mean, standard error)``, as :meth:`EvaluationResult.summary` returns."""


def condition_name(r: float | None) -> str:
    """``"nominal"`` or ``"R<value>"`` (``R1``, ``R0.5``): the key of a condition in results
    and the infix of its ``metrics.csv`` columns."""
    return NOMINAL if r is None else f"R{r:g}"


def _adversary(r: float) -> Callable[[], Any]:
    from uas_sep_env.stages.transforms import GNSSDegradationTransform

    return lambda: GNSSDegradationTransform(r, model="adversarial")


def evaluate_conditions(
    policy: Any,
    r_values: Sequence[float],
    episodes: int,
    seed: int,
    scenario: Scenario | None = None,
) -> dict[str, dict[str, tuple[float, float]]]:
    """Evaluate ``policy`` on nominal observations and under the deterministic adversary at
    each ``R`` of ``r_values``; every condition flies the same traffic (seeds ``seed``+).

    Returns:
        ``condition name -> summary`` (nominal first).
    """
    out: dict[str, dict[str, tuple[float, float]]] = {}
    for r in (None, *r_values):
        transforms = [] if r is None else [_adversary(float(r))]
        result = evaluate(
            policy,
            episodes=episodes,
            seed=seed,
            transforms=transforms,
            scenario=scenario,
            num_envs=min(episodes, 50),
            progress=False,
        )
        out[condition_name(r)] = result.summary()
    return out


def selection_score(results: Mapping[str, Summary], degraded_weight: float) -> float:
    """The selection score of one checkpoint (module docstring); lower is better.

    Args:
        results: ``condition name -> summary``; must hold ``"nominal"``.
        degraded_weight: ``w``, the weight of the mean NMAC/episode of the degraded conditions.
    """
    if NOMINAL not in results:
        raise KeyError(f"selection needs the {NOMINAL!r} condition, got {sorted(results)}")
    nominal = float(results[NOMINAL]["nmac_count"][0])
    degraded = [float(v["nmac_count"][0]) for k, v in results.items() if k != NOMINAL]
    score = nominal + (degraded_weight * sum(degraded) / len(degraded) if degraded else 0.0)
    completed = min(float(v["completed_fraction"][0]) for v in results.values())
    delays = [float(v["mean_delay_fraction"][0]) for v in results.values()]
    delay = max(d for d in delays if not math.isnan(d)) if any(not math.isnan(d) for d in delays) else 0.0
    return score + 100.0 * max(0.0, COMPLETION_TARGET - completed) + 10.0 * max(0.0, delay - DELAY_TARGET)


@dataclass(frozen=True)
class Candidate:
    """A screened checkpoint kept for confirmation.

    Attributes:
        iteration: PPO iteration of the weights (the file is
            :meth:`CandidatePool.path_for` ``(iteration)``).
        screen_score: Its :func:`selection_score` on the screen episodes.
    """

    iteration: int
    screen_score: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Candidate:
        return cls(int(data["iteration"]), float(data["screen_score"]))


class CandidatePool:
    """The ``size`` best-screened checkpoints of a run (lowest score; ties: the later one).

    Args:
        folder: Where candidate checkpoints are written.
        size: How many to keep (0 keeps none).
        candidates: Restored pool (from a resumed run).
    """

    def __init__(self, folder: Path, size: int, candidates: Sequence[Candidate] = ()) -> None:
        self.folder = Path(folder)
        self.size = int(size)
        self.candidates: list[Candidate] = sorted(candidates, key=self._key)

    @staticmethod
    def _key(c: Candidate) -> tuple[float, int]:
        return (c.screen_score, -c.iteration)

    def path_for(self, iteration: int) -> Path:
        return iteration_checkpoint(self.folder, iteration)

    def offer(self, iteration: int, score: float, write: Callable[[Path], object]) -> bool:
        """Keep the checkpoint of ``iteration`` if it is among the ``size`` best so far;
        ``write(path)`` writes it. The file of a candidate pushed out is deleted."""
        if self.size == 0 or math.isnan(score):
            return False
        new = Candidate(iteration, float(score))
        if len(self.candidates) >= self.size and self._key(new) >= self._key(self.candidates[-1]):
            return False
        self.folder.mkdir(parents=True, exist_ok=True)
        write(self.path_for(iteration))
        self.candidates = sorted([*self.candidates, new], key=self._key)
        for dropped in self.candidates[self.size :]:
            self.path_for(dropped.iteration).unlink(missing_ok=True)
        self.candidates = self.candidates[: self.size]
        return True
