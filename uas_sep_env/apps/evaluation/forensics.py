"""Encounter forensics: every NMAC of an evaluation, its window, its class, and what would
have prevented it.

:func:`trace` flies ``policy`` on seeded episodes under a stage stack (as
:func:`~uas_sep_env.apps.evaluation.evaluate` does, through the same runner), cuts the
``window_s`` seconds before each NMAC for both aircraft
(:class:`~uas_sep_env.apps.evaluation.encounters.EncounterWindow`), classifies it
(:func:`~uas_sep_env.apps.evaluation.classify.classify`: geometry and filter involvement), and --
when the stack has an action stage -- replays each NMAC's episode with the pair, or one
aircraft of it, exempt from the filter for the last ``replay_s`` seconds
(:func:`~uas_sep_env.apps.evaluation.counterfactual.replay`). ``uas-sep trace`` prints the table::

    uas-sep trace --policy ppo --filter action --episodes 10
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torchrl.envs import Compose, EnvBase, Transform, TransformedEnv

from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv
from uas_sep_env.validation import check_int

from .classify import GEOMETRIES, INVOLVEMENTS, Classification, classify
from .counterfactual import REPLAY_KINDS, ReplayOutcome, replay
from .encounters import EncounterWindow, OverrideTally, WindowRecorder
from .runner import action_report_keys, run_episodes

__all__ = ["Incident", "ForensicsReport", "trace"]


@dataclass(frozen=True)
class Incident:
    """One NMAC: its window, its class, and its counterfactual replays (by kind)."""

    window: EncounterWindow
    classification: Classification
    replays: dict[str, ReplayOutcome] = field(default_factory=dict)


@dataclass(frozen=True)
class ForensicsReport:
    """Every NMAC of a traced evaluation.

    Attributes:
        label: What was traced (policy and stack).
        episodes: Episodes flown.
        incidents: One :class:`Incident` per NMAC, in episode then time order.
        tally: Every override of the evaluation (not only those near NMACs).
        has_filter: The stack had an action stage.
        replay_s: Seconds of exemption in the replays (0: none run).
    """

    label: str
    episodes: int
    incidents: tuple[Incident, ...]
    tally: OverrideTally
    has_filter: bool
    replay_s: int

    @property
    def nmac_per_episode(self) -> float:
        return len(self.incidents) / self.episodes

    def table(self) -> dict[tuple[str, str], int]:
        """``(geometry, involvement) -> count``."""
        return dict(Counter((i.classification.geometry, i.classification.involvement) for i in self.incidents))

    def prevented(self) -> dict[str, tuple[int, int, int]]:
        """``kind -> (prevented, replayed, diverged)`` over the incidents' replays."""
        out: dict[str, tuple[int, int, int]] = {}
        for kind in REPLAY_KINDS:
            runs = [i.replays[kind] for i in self.incidents if kind in i.replays]
            if runs:
                ok = [r for r in runs if not r.diverged]
                out[kind] = (sum(r.prevented for r in ok), len(ok), len(runs) - len(ok))
        return out

    def summary(self) -> dict[str, Any]:
        """Plain data: counts by class, override facts, replay outcomes, timings."""
        firsts = [i.classification.first_override_s for i in self.incidents
                  if math.isfinite(i.classification.first_override_s)]
        return {
            "label": self.label, "episodes": self.episodes, "nmacs": len(self.incidents),
            "nmac_per_episode": self.nmac_per_episode,
            "by_geometry": dict(Counter(i.classification.geometry for i in self.incidents)),
            "by_involvement": dict(Counter(i.classification.involvement for i in self.incidents)),
            "table": {f"{g} / {v}": n for (g, v), n in sorted(self.table().items())},
            "turning": sum(i.classification.turning for i in self.incidents),
            "both_at_floor": sum(i.classification.at_floor for i in self.incidents),
            "median_first_override_to_nmac_s": float(np.median(firsts)) if firsts else math.nan,
            "overrides": {**vars(self.tally), **self.tally.shares()},
            "replays": {k: {"prevented": p, "replayed": n, "diverged": d}
                        for k, (p, n, d) in self.prevented().items()},
            "replay_s": self.replay_s,
        }

    def format(self) -> str:
        """The class table, override facts and replay outcomes, as text."""
        lines = [f"{self.label}: {len(self.incidents)} NMACs in {self.episodes} episodes "
                 f"({self.nmac_per_episode:.2f}/episode)"]
        table = self.table()
        involvements = [v for v in INVOLVEMENTS if any(k[1] == v for k in table)]
        if table:
            width = max(len(v) for v in involvements) + 2
            lines.append("geometry".ljust(10) + "".join(v.rjust(width) for v in involvements) + "total".rjust(8))
            for g in GEOMETRIES:
                row = [table.get((g, v), 0) for v in involvements]
                if sum(row):
                    lines.append(g.ljust(10) + "".join(str(x).rjust(width) for x in row) + str(sum(row)).rjust(8))
        s = self.summary()
        if self.has_filter:
            o = s["overrides"]
            lines.append(f"overrides: {o['overrides']} of {o['decisions']} decisions "
                         f"({100 * o['override_rate']:.2f} %); "
                         f"vetoed accelerations {100 * o['vetoed_acceleration_share']:.0f} %, to decelerate "
                         f"{100 * o['to_decelerate_share']:.0f} %, decelerate at the speed floor "
                         f"{100 * o['decelerate_at_floor_share']:.0f} %; infeasible {o['infeasible']}")
            lines.append(f"median time from the first override in the window to the NMAC: "
                         f"{s['median_first_override_to_nmac_s']:.0f} s; both at the floor: {s['both_at_floor']}")
        for kind, r in s["replays"].items():
            lines.append(f"replay {kind} (last {self.replay_s} s): prevented {r['prevented']} of {r['replayed']}"
                         + (f" ({r['diverged']} diverged)" if r["diverged"] else ""))
        return "\n".join(lines)

    def write_json(self, path: str | Path, windows: bool = False, overwrite: bool = True) -> None:
        """The summary (and, with ``windows``, every window's frames) as JSON (atomically; an
        existing file is replaced only with ``overwrite``, else ``FileExistsError``)."""
        import json

        from uas_sep_env.files import json_safe, write_text_atomic

        data = self.summary()
        data["incidents"] = [
            {"seed": i.window.seed, "aircraft": list(i.window.aircraft), "onset_s": i.window.onset_s,
             **{k: v for k, v in vars(i.classification).items()},
             "replays": {k: {"prevented": r.prevented, "other_nmacs": r.other_nmacs, "diverged": r.diverged}
                         for k, r in i.replays.items()},
             **({"window": i.window.to_dict()} if windows else {})}
            for i in self.incidents]
        write_text_atomic(path, json.dumps(json_safe(data), indent=1, allow_nan=False) + "\n", "--json", overwrite)


def _build(spec: Any) -> Transform:
    from .evaluate import _build_transform

    return _build_transform(spec)


def trace(policy: Callable[..., Any], transforms: Sequence[Any] = (), *, episodes: int = 10, seed: int = 0,
          window_s: int = 60, replay_s: int = 30, replays: bool = True, num_envs: int | None = None,
          scenario: Any = None, label: str = "", **env_kwargs: Any) -> ForensicsReport:
    """Trace every NMAC of ``episodes`` seeded episodes (module docstring).

    Args:
        policy: Deterministic callable on a TensorDict (replays re-fly its decisions).
        transforms: Stage transforms or zero-argument factories, innermost first (as for
            :func:`~uas_sep_env.apps.evaluation.evaluate`).
        episodes, seed: Episode ``k`` flies the traffic of seed ``seed + k``.
        window_s: Seconds kept before each NMAC (1 to 600).
        replay_s: Seconds of exemption in the replays (1 to ``window_s - 1``; checked when
            ``replays``).
        replays: Run the counterfactual replays (needs an action stage).
        num_envs: Rows stepped together (default ``min(episodes, 25)``).

    Raises:
        ValueError: out-of-range arguments.
    """
    episodes = check_int(episodes, "episodes", 1)
    window_s = check_int(window_s, "window_s", 1, 600)
    if replays:
        replay_s = check_int(replay_s, "replay_s", 1, max(window_s - 1, 1))
    num_envs = check_int(min(episodes, 25) if num_envs is None else num_envs, "num_envs", 1)
    factories = [lambda t=t: _build(t) for t in transforms]
    if hasattr(policy, "reset"):
        policy.reset(seed)
    incidents: list[tuple[EncounterWindow, Classification]] = []
    tally = OverrideTally()
    has_filter = False
    with torch.no_grad():
        for first in range(0, episodes, num_envs):
            rows = min(num_envs, episodes - first)
            base = UASSepTorchEnv(num_envs=rows, scenario=scenario, **env_kwargs)
            env: EnvBase = TransformedEnv(base, Compose(*[f() for f in factories])) if factories else base
            keys = action_report_keys(env)
            has_filter = bool(keys)
            seeds = [seed + first + b for b in range(rows)]
            recorder = WindowRecorder(base, seeds, keys, window_s)
            run_episodes(env, base, policy, seeds, observe=recorder)
            incidents.extend((w, classify(w, bool(keys))) for w in recorder.windows)
            for name, value in vars(recorder.tally).items():
                setattr(tally, name, getattr(tally, name) + value)
        outcomes: list[ReplayOutcome] = []
        if replays and has_filter and incidents:
            outcomes = replay(policy, [w for w, _ in incidents], factories, replay_s=replay_s, scenario=scenario,
                              num_envs=max(num_envs, 1), **env_kwargs)
    by_window: dict[int, dict[str, ReplayOutcome]] = {}
    for outcome in outcomes:
        by_window.setdefault(id(outcome.replay.window), {})[outcome.replay.kind] = outcome
    return ForensicsReport(label=label, episodes=episodes,
                           incidents=tuple(Incident(w, c, by_window.get(id(w), {})) for w, c in incidents),
                           tally=tally, has_filter=has_filter, replay_s=replay_s if outcomes else 0)
