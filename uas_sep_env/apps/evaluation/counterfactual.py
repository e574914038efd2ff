"""Counterfactual replays of NMACs: the same seeded episode, with chosen aircraft exempt from
the action filter for chosen seconds.

:class:`FilterExemption` is a TorchRL transform placed innermost in the stack (its inverse
runs last, just before the simulator): for the exempt aircraft of each row, at decision times
``start_s <= t < end_s``, it restores the policy's code that the action stage recorded under
``("agents", "info", <report key>, "nominal_action")``. Every other decision, and everything
before ``start_s``, is the original run's (stages and the policy are deterministic functions
of the episode seed), which :func:`replay` checks on the pair's trajectory.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import Compose, Transform, TransformedEnv

from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv
from uas_sep_env.keys import ACTION_KEY, report_key

from .encounters import EncounterWindow
from .runner import action_report_keys, run_episodes

__all__ = ["FilterExemption", "Replay", "ReplayOutcome", "REPLAY_KINDS", "replay"]

REPLAY_KINDS: tuple[str, ...] = ("both_nominal", "first_exempt", "second_exempt")
"""For the last ``replay_s`` seconds before the onset: both aircraft fly the policy's codes;
only the lower slot does; only the higher slot does."""


class FilterExemption(Transform):
    """Restore the policy's code for exempt aircraft at exempt times (module docstring).

    Args:
        report: ``report_key`` of the action stage to undo (e.g. ``"cbf"``).
        exempt: ``(B, N)`` bool, the aircraft exempt in each row.
        start_s, end_s: ``(B,)`` decision times (s) bounding the exemption, ``[start, end)``.
    """

    def __init__(self, report: str, exempt: torch.Tensor, start_s: torch.Tensor, end_s: torch.Tensor) -> None:
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=[ACTION_KEY], out_keys_inv=[ACTION_KEY])
        if exempt.dtype != torch.bool or exempt.ndim != 2:
            raise TypeError(f"exempt must be a (B, N) bool tensor, got {exempt.dtype} {tuple(exempt.shape)}")
        if start_s.shape != (exempt.shape[0],) or end_s.shape != start_s.shape:
            raise ValueError(f"start_s and end_s must have shape ({exempt.shape[0]},)")
        self.report = report
        self.exempt, self.start_s, self.end_s = exempt, start_s, end_s

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        nominal = tensordict.get(report_key(self.report, "nominal_action"), None)
        if nominal is None:
            raise KeyError(f"FilterExemption needs {report_key(self.report, 'nominal_action')}: place it inside "
                           "(before, in Compose order) the action stage it exempts")
        air = self.parent.base_env.airspace
        now = air.time_s.to(self.start_s.device)
        window = (now >= self.start_s) & (now < self.end_s)
        mask = (self.exempt & window.unsqueeze(-1)).to(nominal.device).reshape(nominal.shape)
        tensordict.set(ACTION_KEY, torch.where(mask, nominal, tensordict.get(ACTION_KEY)))
        return tensordict


@dataclass(frozen=True)
class Replay:
    """One counterfactual: ``kind`` of :data:`REPLAY_KINDS` for one NMAC window."""

    window: EncounterWindow
    kind: str
    start_s: float
    end_s: float

    @property
    def exempt(self) -> tuple[int, ...]:
        i, j = self.window.aircraft
        return {"both_nominal": (i, j), "first_exempt": (i,), "second_exempt": (j,)}[self.kind]


@dataclass(frozen=True)
class ReplayOutcome:
    """What a replay changed.

    Attributes:
        replay: The replay.
        prevented: The pair had no NMAC from ``start_s`` to the end of the episode.
        other_nmacs: NMACs the two aircraft had with *other* aircraft from ``start_s`` on
            (side effects of the exemption).
        nmac_count: The replayed episode's NMAC count.
        diverged: The pair's trajectory differed from the original before ``start_s`` (a
            non-deterministic policy or stage; the replay proves nothing then).
    """

    replay: Replay
    prevented: bool
    other_nmacs: int
    nmac_count: int
    diverged: bool


class _PairWatch:
    """``observe`` hook of a replay batch: NMACs involving each row's pair, and the pair's
    position at the last frame before the exemption."""

    def __init__(self, base: UASSepTorchEnv, replays: Sequence[Replay]) -> None:
        self.base = base
        self.replays = replays
        self.pair_nmac = [False] * len(replays)
        self.other = [0] * len(replays)
        self.before: list[np.ndarray | None] = [None] * len(replays)

    def __call__(self, td: TensorDictBase, running: torch.Tensor) -> None:
        air = self.base.airspace
        time = air.time_s.cpu()
        for b, rp in enumerate(self.replays):
            if abs(float(time[b]) - rp.start_s) < 0.5:
                self.before[b] = air.position_m[b, list(rp.window.aircraft)].cpu().numpy()
        for row, i, j in air.last_nmac.pairs.tolist():
            rp = self.replays[row]
            if not bool(running[row]) or float(time[row]) < rp.start_s:
                continue
            pair = set(rp.window.aircraft)
            if {i, j} == pair:
                self.pair_nmac[row] = True
            elif i in pair or j in pair:
                self.other[row] += 1


def _before_start(window: EncounterWindow, start_s: float) -> np.ndarray | None:
    hit = np.nonzero(np.abs(window.time_s - start_s) < 0.5)[0]
    return window.position_m[:, hit[0]] if hit.size else None


def replay(policy: Callable[[TensorDictBase], TensorDictBase], windows: Sequence[EncounterWindow],
           transforms: Sequence[Callable[[], Transform]], *, replay_s: int, scenario: Any = None,
           num_envs: int = 25, kinds: Sequence[str] = REPLAY_KINDS, **env_kwargs: Any) -> list[ReplayOutcome]:
    """Replay every window's episode once per ``kind``, exempting the aircraft of the kind for
    the ``replay_s`` seconds of decisions before the onset (batched, ``num_envs`` rows at a
    time; each row re-flies its whole episode from the same seed).

    Raises:
        ValueError: the stack has no action stage, or an unknown kind.
    """
    for kind in kinds:
        if kind not in REPLAY_KINDS:
            raise ValueError(f"unknown replay kind {kind!r}; choose from {REPLAY_KINDS}")
    plans = [Replay(w, kind, w.onset_s - replay_s, w.onset_s) for w in windows for kind in kinds]
    out: list[ReplayOutcome] = []
    for first in range(0, len(plans), num_envs):
        batch = plans[first:first + num_envs]
        base = UASSepTorchEnv(num_envs=len(batch), scenario=scenario, **env_kwargs)
        stages = [t() for t in transforms]
        keys = action_report_keys(stages)
        if not keys:
            raise ValueError("counterfactual replays need an action stage in the stack")
        exempt = torch.zeros(len(batch), base.n_flights, dtype=torch.bool)
        for b, rp in enumerate(batch):
            exempt[b, list(rp.exempt)] = True
        start = torch.tensor([rp.start_s for rp in batch], dtype=base.airspace.dtype)
        end = torch.tensor([rp.end_s for rp in batch], dtype=base.airspace.dtype)
        exemption = FilterExemption(keys[-1], exempt.to(base.device), start.to(base.device), end.to(base.device))
        env = TransformedEnv(base, Compose(exemption, *stages))
        watch = _PairWatch(base, batch)
        records, _ = run_episodes(env, base, policy, [rp.window.seed for rp in batch], observe=watch)
        for b, rp in enumerate(batch):
            original = _before_start(rp.window, rp.start_s)
            seen = watch.before[b]
            diverged = original is not None and (seen is None or not np.allclose(seen, original, atol=1e-3))
            out.append(ReplayOutcome(rp, prevented=not watch.pair_nmac[b], other_nmacs=watch.other[b],
                                     nmac_count=records[b].nmac_count, diverged=bool(diverged)))
    return out
