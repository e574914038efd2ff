"""Record the seconds before every NMAC: a ring buffer of frames and the windows cut from it.

A **frame** ``t`` is one environment step: the decision taken at ``t - 1`` (the policy's
input, its nominal codes and the codes applied after every action stage) and the truth it
led to at ``t`` (true position, speed, heading). When the NMAC of a pair ``(i, j)`` begins at
step ``t0``, :class:`WindowRecorder` cuts the last ``window_s`` frames of both aircraft into an
:class:`EncounterWindow` (arrays ``(2, T, ...)``: aircraft ``i`` first). The recorder is an
``observe`` hook of :func:`uas_sep_env.apps.evaluation.runner.run_episodes`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase

from uas_sep_env.constants import CRUISE_SPEED_MPS, MIN_SPEED_MPS
from uas_sep_env.keys import ACTION_KEY, INTRUDER_IDS_KEY, OBSERVATION_KEY, report_key
from uas_sep_env.layout import ObservationLayout

__all__ = ["EncounterWindow", "WindowRecorder", "OverrideTally"]

_FLOOR_TOLERANCE_MPS = 1e-3
_DECISION_FIELDS = ("slack", "nominal_action", "filtered_action", "overridden", "infeasible")


@dataclass(frozen=True)
class EncounterWindow:
    """The frames before one NMAC, for both aircraft (index 0: the lower slot ``i``).

    Attributes:
        seed: Traffic seed of the episode.
        aircraft: ``(i, j)`` flight slots.
        onset_s: Episode time (s) at which the pair first came within 100 m.
        time_s: ``(T,)`` frame times (s), the last equal to ``onset_s``.
        position_m: ``(2, T, 2)`` true east/north position after each step (m).
        speed_mps, heading_rad: ``(2, T)`` true speed (m/s) and heading (rad).
        active: ``(2, T)`` bool, flying at the frame.
        nominal_action, action: ``(2, T)`` int codes 0/1/2: the policy's and the applied.
        overridden, infeasible: ``(2, T)`` bool, as reported by the action stages (all
            ``False`` without one).
        observed_speed_mps: ``(2, T)`` own speed in the policy's input (m/s).
        observed_partner: ``(2, T, 5)`` the partner's intruder slot in the policy's input
            (``rel_east, rel_north, speed, heading, valid``; NaN while not in view).
        diagnostics: Named ``(2, T)`` stage diagnostics at decision time (e.g.
            ``"cbf.min_barrier"``, the worst-case barrier).
    """

    seed: int
    aircraft: tuple[int, int]
    onset_s: float
    time_s: np.ndarray
    position_m: np.ndarray
    speed_mps: np.ndarray
    heading_rad: np.ndarray
    active: np.ndarray
    nominal_action: np.ndarray
    action: np.ndarray
    overridden: np.ndarray
    infeasible: np.ndarray
    observed_speed_mps: np.ndarray
    observed_partner: np.ndarray
    diagnostics: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def frames(self) -> int:
        return int(self.time_s.shape[0])

    def separation_m(self) -> np.ndarray:
        """``(T,)`` true distance between the two aircraft (m)."""
        return np.hypot(*(self.position_m[0] - self.position_m[1]).T)

    def to_dict(self) -> dict[str, Any]:
        """Plain data (lists), for JSON."""
        out: dict[str, Any] = {"seed": self.seed, "aircraft": list(self.aircraft), "onset_s": self.onset_s}
        for name in ("time_s", "position_m", "speed_mps", "heading_rad", "active", "nominal_action", "action",
                     "overridden", "infeasible", "observed_speed_mps", "observed_partner"):
            out[name] = np.asarray(getattr(self, name)).tolist()
        out["diagnostics"] = {k: v.tolist() for k, v in self.diagnostics.items()}
        return out


@dataclass
class OverrideTally:
    """Every override of an evaluation, by what it did (counts over active aircraft-steps).

    Attributes:
        decisions: Active aircraft-steps.
        overrides: Decisions an action stage changed.
        vetoed_accelerations: Overrides of a nominal "accelerate".
        to_decelerate: Overrides whose applied code is "decelerate".
        decelerate_at_floor: Overrides commanding "decelerate" to an aircraft already at the
            7.5 m/s floor (a no-op).
        infeasible: Decisions where no code met the stage's condition.
    """

    decisions: int = 0
    overrides: int = 0
    vetoed_accelerations: int = 0
    to_decelerate: int = 0
    decelerate_at_floor: int = 0
    infeasible: int = 0

    def shares(self) -> dict[str, float]:
        """Rates: overrides and infeasibility per decision; the others per override."""
        per = self.overrides or math.nan
        return {"override_rate": self.overrides / (self.decisions or math.nan),
                "infeasible_rate": self.infeasible / (self.decisions or math.nan),
                "vetoed_acceleration_share": self.vetoed_accelerations / per,
                "to_decelerate_share": self.to_decelerate / per,
                "decelerate_at_floor_share": self.decelerate_at_floor / per}


class WindowRecorder:
    """``observe`` hook of :func:`run_episodes` keeping the last ``window_s`` frames of every
    row and cutting an :class:`EncounterWindow` at each NMAC onset.

    Args:
        base: The :class:`~uas_sep_env.adapters.envs.torchrl_env.UASSepTorchEnv` under the stack.
        seeds: Traffic seed of each row.
        report_keys: ``report_key`` of the action stages (``()`` without one); their
            per-aircraft diagnostics (e.g. ``min_barrier``) are kept too.
        window_s: Frames kept before each NMAC (s, >= 1).
    """

    def __init__(self, base: Any, seeds: list[int], report_keys: tuple[str, ...], window_s: int) -> None:
        air = base.airspace
        b, n = base.batch_size[0], base.n_flights
        self.layout: ObservationLayout = air.layout
        self.seeds = seeds
        self.report_keys = report_keys
        self.window = window_s
        self.step = 0
        self.windows: list[EncounterWindow] = []
        self.tally = OverrideTally()
        w, f, k = window_s, self.layout.size, self.layout.num_intruders
        device, dtype = air.device, air.dtype
        self._time = torch.zeros(w, b, dtype=dtype, device=device)
        self._position = torch.zeros(w, b, n, 2, dtype=dtype, device=device)
        self._speed = torch.zeros(w, b, n, dtype=dtype, device=device)
        self._heading = torch.zeros(w, b, n, dtype=dtype, device=device)
        self._active = torch.zeros(w, b, n, dtype=torch.bool, device=device)
        self._codes = torch.zeros(w, 2, b, n, dtype=torch.long, device=device)
        self._flags = torch.zeros(w, 2, b, n, dtype=torch.bool, device=device)
        self._observation = torch.zeros(w, b, n, f, dtype=dtype, device=device)
        self._ids = torch.full((w, b, n, k), -1, dtype=torch.long, device=device)
        self._diagnostics: dict[str, torch.Tensor] = {}
        self._speed_before = torch.full((b, n), CRUISE_SPEED_MPS, dtype=dtype, device=device)
        self._base = base

    def __call__(self, td: TensorDictBase, running: torch.Tensor) -> None:
        air = self._base.airspace
        b, n = air.active.shape
        slot = self.step % self.window
        decided = td.get(("agents", "active")).reshape(b, n) & running.unsqueeze(-1)
        # The root holds the policy's codes; each action stage's decision of this step is in
        # "next" (the innermost stage's filtered codes reached the simulator).
        nominal = applied = td.get(ACTION_KEY).reshape(b, n).long()
        overridden, infeasible = torch.zeros_like(decided), torch.zeros_like(decided)
        if self.report_keys:
            inner, outer = self.report_keys[0], self.report_keys[-1]
            nominal = td.get(("next", *report_key(outer, "nominal_action"))).reshape(b, n).long()
            applied = td.get(("next", *report_key(inner, "filtered_action"))).reshape(b, n).long()
        for key in self.report_keys:
            overridden = overridden | td.get(("next", *report_key(key, "overridden"))).reshape(b, n)
            infeasible = infeasible | td.get(("next", *report_key(key, "infeasible"))).reshape(b, n)
        overridden, infeasible = overridden & decided, infeasible & decided
        self._tally(decided, nominal, applied, overridden, infeasible)
        self._time[slot] = air.time_s
        self._position[slot] = air.position_m
        self._speed[slot] = air.speed_mps
        self._heading[slot] = air.heading_rad
        self._active[slot] = air.active
        self._codes[slot, 0], self._codes[slot, 1] = nominal, applied
        self._flags[slot, 0], self._flags[slot, 1] = overridden, infeasible
        self._observation[slot] = td.get(OBSERVATION_KEY).reshape(b, n, -1)
        self._ids[slot] = td.get(INTRUDER_IDS_KEY).reshape(b, n, -1)
        for key in self.report_keys:
            group = td.get(report_key(key, "slack")[:-1])
            for name in group.keys():
                value = group.get(name)
                if name in _DECISION_FIELDS or value.shape[-1] != 1 or not value.is_floating_point():
                    continue
                label = f"{key}.{name}"
                if label not in self._diagnostics:
                    self._diagnostics[label] = torch.full((self.window, b, n), math.nan, dtype=value.dtype,
                                                          device=value.device)
                self._diagnostics[label][slot] = value.reshape(b, n)
        self._speed_before = air.speed_mps.clone()
        self.step += 1
        pairs = air.last_nmac.pairs
        if pairs.shape[0]:
            for row, i, j in pairs.tolist():
                if bool(running[row]):
                    self.windows.append(self._cut(row, i, j))

    def _tally(self, decided: torch.Tensor, nominal: torch.Tensor, applied: torch.Tensor,
               overridden: torch.Tensor, infeasible: torch.Tensor) -> None:
        t = self.tally
        t.decisions += int(decided.sum())
        t.overrides += int(overridden.sum())
        t.infeasible += int(infeasible.sum())
        t.vetoed_accelerations += int((overridden & (nominal == 2)).sum())
        to_decel = overridden & (applied == 0)
        t.to_decelerate += int(to_decel.sum())
        t.decelerate_at_floor += int((to_decel & (self._speed_before <= MIN_SPEED_MPS + _FLOOR_TOLERANCE_MPS)).sum())

    def _cut(self, row: int, i: int, j: int) -> EncounterWindow:
        frames = min(self.step, self.window)
        order = torch.tensor([(self.step - frames + m) % self.window for m in range(frames)],
                             device=self._time.device)
        both = torch.tensor([i, j], device=self._time.device)

        def take(buffer: torch.Tensor) -> np.ndarray:  # (W, B, N, ...) -> (2, T, ...)
            return buffer[order][:, row][:, both].transpose(0, 1).cpu().numpy()

        observation = self._observation[order][:, row][:, both]               # (T, 2, F)
        ids = self._ids[order][:, row][:, both]                                 # (T, 2, K)
        k, size = self.layout.num_intruders, self.layout.intruder_size
        intruders = observation[..., self.layout.own_size:].reshape(frames, 2, k, size)
        partner = torch.stack([both.new_tensor(j), both.new_tensor(i)]).reshape(1, 2, 1)
        seen = ids == partner                                                   # (T, 2, K)
        picked = (intruders * seen.unsqueeze(-1)).sum(-2)
        picked = torch.where(seen.any(-1, keepdim=True), picked, torch.full_like(picked, math.nan))
        codes, flags = self._codes[order][:, :, row][:, :, both], self._flags[order][:, :, row][:, :, both]
        diagnostics = {label: buffer[order][:, row][:, both].T.cpu().numpy()
                       for label, buffer in self._diagnostics.items()}
        return EncounterWindow(
            seed=int(self.seeds[row]), aircraft=(i, j), onset_s=float(self._time[order[-1], row]),
            time_s=self._time[order][:, row].cpu().numpy(), position_m=take(self._position),
            speed_mps=take(self._speed), heading_rad=take(self._heading), active=take(self._active),
            nominal_action=codes[:, 0].T.cpu().numpy(), action=codes[:, 1].T.cpu().numpy(),
            overridden=flags[:, 0].T.cpu().numpy(), infeasible=flags[:, 1].T.cpu().numpy(),
            observed_speed_mps=observation[..., self.layout.own_index("speed")].T.cpu().numpy(),
            observed_partner=picked.transpose(0, 1).cpu().numpy(), diagnostics=diagnostics,
        )
