"""``UASSep-v0``: the Gymnasium environment (the batched core with one row)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from uas_sep_env.cost import CostFunction
from uas_sep_env.reward import RewardFunction
from uas_sep_env.rng import MAX_SEED
from uas_sep_env.scenario import Scenario
from uas_sep_env.simulator.core import BatchedAirspace, ScenarioSource, StepResult, check_seed
from uas_sep_env.simulator.host_state import host_array
from uas_sep_env.stages.base import Stage
from uas_sep_env.stages.plan import StagePlan, hand_to
from uas_sep_env.validation import check_action_codes

from ._build import make_airspace
from ._keywords import reject_unknown_keywords
from ._reports import ReportTally

__all__ = ["UASSepEnv", "observation_space_for", "step_info"]


def observation_space_for(airspace: BatchedAirspace, layout=None) -> spaces.Dict:  # type: ignore[no-untyped-def]
    """The Dict space of one airspace: ``observation`` ``(N, F)`` Box and ``active`` ``(N,)``."""
    layout = airspace.layout if layout is None else layout
    low, high = layout.bounds()
    n = airspace.n_flights
    return spaces.Dict({
        "observation": spaces.Box(np.tile(low, (n, 1)), np.tile(high, (n, 1)), dtype=np.float32),
        "active": spaces.MultiBinary(n),
    })


def _host(x: torch.Tensor) -> np.ndarray:
    """``x`` as a NumPy array: a zero-copy view on the CPU (no torch operator dispatched),
    a device-to-host copy elsewhere."""
    return x.numpy() if x.device.type == "cpu" else x.cpu().numpy()


def _device_array(owner: Any, name: str) -> np.ndarray:
    return _host(getattr(owner, name))


def _field_reader(device: torch.device) -> Callable[[Any, str], np.ndarray]:
    """How to read the tensor attribute ``name`` of a :class:`StepResult` or the simulator as
    a NumPy array: on the CPU the fused step's own array where it has one (no conversion),
    elsewhere a device-to-host copy."""
    return host_array if device.type == "cpu" else _device_array


def step_info(airspace: BatchedAirspace, result: StepResult, row: int) -> dict[str, Any]:
    """Truth for one row as NumPy copies: what filters and policies must not see, but users need."""
    field = _field_reader(airspace.device)
    active = field(result, "active")[row].copy()
    positions = field(airspace, "position_m")[row].copy()
    positions[~active] = 0.0  # slots not flying have no position (as their rows)
    agent_costs = field(result, "cost")[row].copy()
    events = field(result.nmac, "pairs")
    nmac_pairs = events[events[:, 0] == row, 1:] if len(events) else np.zeros((0, 2), np.int64)
    return {
        "agent_rewards": field(result, "reward")[row].copy(),
        "agent_costs": agent_costs,
        "cost": float(agent_costs.sum()),
        "active": active,
        "acted": field(result, "acted")[row].copy(),
        "arrived": field(result, "arrived")[row].copy(),
        "nmac_pairs": nmac_pairs,
        "nmac_count": int(field(airspace.safety, "nmac_count")[row]),
        "nearest_separation_m": field(result, "nearest_separation_m")[row].copy(),
        "positions_m": positions,
        "intruder_ids": field(result, "intruder_ids")[row].copy(),
        "time_s": float(field(airspace, "time_s")[row]),
    }


class UASSepEnv(gym.Env):
    """Many small UAS on structured crossing and merging routes; speed-only deconfliction.

    ## Description
    Flights spawn on a seeded schedule at the origins of fixed ~10 km routes (default
    scenario: 6 routes, 4 crossings, 2 merges, 65 flights an episode), fly at 20 m/s cruise
    and leave when they reach the end of their route. Every second, each flying aircraft
    commands decelerate / hold / accelerate (2.57 m/s, kept within 7.5-36 m/s); headings
    follow the route. Each aircraft sees the K nearest intruders within the Remote ID
    sensing range. An NMAC is two aircraft closer than 100 m.

    ## Observation
    ``Dict(observation=Box(N, F), active=MultiBinary(N))`` for ``N`` flight slots. Row
    ``i`` is aircraft ``i``'s observation in the layout of
    :class:`uas_sep_env.layout.ObservationLayout` (physical units: m, m/s, rad; see the
    README table); rows of aircraft not flying (not yet spawned or arrived) are zeros and
    ``active[i] = 0``.

    ## Actions
    ``MultiDiscrete([3] * N)``: code 0 decelerates, 1 holds, 2 accelerates. Codes of slots
    not flying are ignored (but must still be valid codes).

    ## Reward and cost
    Sum over flying aircraft of the per-aircraft reward (default
    :class:`uas_sep_env.reward.SeparationReward`); per-aircraft rewards are in
    ``info["agent_rewards"]``. The safety cost (safe-RL convention, default
    :class:`uas_sep_env.cost.NMACCost`: an NMAC that begins costs 1, half to each of its
    aircraft) is ``info["cost"]`` (team sum) and ``info["agent_costs"]`` (per slot);
    :class:`uas_sep_env.wrappers.SafetyGymnasiumStep` returns it in the step tuple.

    ## Episode end
    Terminated when every flight has arrived; truncated at the scenario's ``time_limit_s``.
    Stepping a finished episode raises :class:`gymnasium.error.ResetNeeded`.

    ## Info
    ``agent_rewards``, ``agent_costs``, ``cost``, ``active``, ``acted``, ``arrived`` (per
    slot), ``nmac_pairs`` (pairs ``(i, j)``, ``i < j``, whose NMAC began this step),
    ``nmac_count``, ``nearest_separation_m``, ``positions_m`` (true, ``(N, 2)``, zeros for
    slots not flying), ``intruder_ids`` (``(N, K)`` int64 flight slot in each intruder slot,
    -1 where empty), ``time_s``; at the episode's end also ``episode_stats`` (see
    :meth:`BatchedAirspace.episode_stats`).

    ## Arguments
    * ``scenario``: ``None`` (default scenario), a :class:`Scenario`, a path to a
      ``.json``/``.toml`` scenario file, or a scenario source such as
      :class:`~uas_sep_env.scenario_generator.RandomScenarios`.
    * ``stages``: a threat model and safety filters the simulator runs itself, innermost
      first (``[GNSSDegrader(0.5), CBFSafetyFilter(0.5)]``, see :mod:`uas_sep_env.stages.plan`):
      the observation space is widened by their margins, the action filters filter the
      action given to :meth:`step` and report in ``info[report_key]`` (and
      ``info[report_key + "_episode"]`` at the episode's end), published Remote ID
      quantities in ``info["remote_id"]``: as the wrapper stack of the same stages, bit
      for bit.
    * ``sensing_range_m`` (750), ``num_intruders`` (8), ``reward_fn``, ``cost_fn``,
      ``render_mode`` (``"rgb_array"`` or ``"human"``), ``device`` (torch device of the core),
      ``kernel`` (``"auto"``, ``"torch"`` or ``"fused"``; equal outputs, see
      :class:`~uas_sep_env.simulator.core.BatchedAirspace`).

    ## Seeds
    ``reset(seed=s)`` takes ints in ``[0, 2**32)``; larger or negative seeds raise.

    ## Version history
    * v0: initial release.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}

    def __init__(self, scenario: Scenario | ScenarioSource | str | Path | None = None,
                 sensing_range_m: float = 750.0, num_intruders: int = 8,
                 reward_fn: RewardFunction | None = None, render_mode: str | None = None,
                 device: torch.device | str = "cpu", cost_fn: CostFunction | None = None,
                 kernel: str = "auto", stages: StagePlan | Sequence[Stage] | None = None,
                 **unknown: Any) -> None:
        reject_unknown_keywords(type(self), unknown, "gymnasium")  # R=..., R_max=...: name the wrapper
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, "
                             f"got {render_mode!r}")
        self.airspace = make_airspace(scenario, 1, sensing_range_m, num_intruders, reward_fn, device,
                                      cost_fn=cost_fn, kernel=kernel, stages=stages)
        self.render_mode = render_mode
        plan = self.airspace.stages
        self._tally = None if plan is None else ReportTally(plan, 1)
        self.layout = self.airspace.layout if plan is None else plan.layout
        self._field = _field_reader(self.airspace.device)
        self.n_flights = self.airspace.n_flights
        self.observation_space = observation_space_for(self.airspace, self.layout)
        self.action_space = spaces.MultiDiscrete(np.full(self.n_flights, 3, dtype=np.int64))
        self._seeded = False
        self._episode_over = True  # until the first reset
        self._renderer = None
        self._last_nmac_positions = np.zeros((0, 2))

    def hand_stages(self, stages: Sequence[Stage]) -> StagePlan:
        """Run ``stages`` (the stage objects of the wrappers directly on this env, innermost
        first) after the ones this env was built with
        (:meth:`uas_sep_env.simulator.core.BatchedAirspace.hand_stages`): the observation space and
        :attr:`layout` become the stack's; the next call must be :meth:`reset`."""
        plan, changed = hand_to(self.airspace, stages)
        if changed:
            self._tally = ReportTally(plan, 1)
            self.layout = plan.layout
            self.observation_space = observation_space_for(self.airspace, self.layout)
            self._episode_over = True
        return plan

    def _obs(self, result: StepResult) -> dict[str, np.ndarray]:
        return {
            "observation": self._field(result, "observation")[0].copy(),
            "active": self._field(result, "active")[0].astype(np.int8),
        }

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):  # type: ignore[override]
        if seed is not None:
            seed = check_seed(seed)
        super().reset(seed=seed)
        if seed is not None:
            self.airspace.seed_row(0, seed)
        elif not self._seeded:
            self.airspace.seed_row(0, int(self.np_random.integers(0, MAX_SEED)))
        self._seeded = True
        self._episode_over = False
        result = self.airspace.reset()
        self._last_nmac_positions = np.zeros((0, 2))
        info = step_info(self.airspace, result, 0)
        if self._tally is not None:
            self._tally.restart()
            info.update(self._tally.info(result, np.zeros(1, dtype=bool), row=0))
        if self.render_mode == "human":
            self.render()
        return self._obs(result), info

    def step(self, action):  # type: ignore[no-untyped-def]
        if self._episode_over:
            raise gym.error.ResetNeeded("the episode has ended (or never started): call reset() "
                                        "before step()")
        codes = check_action_codes(action, (self.n_flights,))
        result = self.airspace.step(self._action_tensor(codes))
        info = step_info(self.airspace, result, 0)
        terminated = bool(self._field(result, "terminated")[0])
        truncated = bool(self._field(result, "truncated")[0])
        if terminated or truncated:
            self._episode_over = True
            info["episode_stats"] = {k: v[0].item() for k, v in self.airspace.episode_stats().items()}
        if self._tally is not None:
            info.update(self._tally.info(result, np.array([terminated or truncated]), row=0))
        pairs = info["nmac_pairs"]
        if len(pairs):
            self._last_nmac_positions = info["positions_m"][pairs].mean(axis=1)
        reward = float(result.reward.sum())  # one row: the sum over its aircraft
        if self.render_mode == "human":
            self.render()
        return self._obs(result), reward, terminated, truncated, info

    def _action_tensor(self, codes: np.ndarray | torch.Tensor) -> torch.Tensor:
        """Validated ``(N,)`` codes as the core's ``(1, N)`` int64 tensor (sharing a CPU
        int64 array's memory: the core reads the codes once and keeps nothing)."""
        if isinstance(codes, np.ndarray) and self.airspace.device.type == "cpu":
            array = np.ascontiguousarray(codes, dtype=np.int64)
            if not array.flags.writeable:  # torch.from_numpy warns on read-only arrays
                array = array.copy()
            return torch.from_numpy(array.reshape(1, -1))
        return torch.as_tensor(np.asarray(codes, dtype=np.int64), device=self.airspace.device).unsqueeze(0)

    def render(self):  # type: ignore[no-untyped-def]
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' "
                            "or 'human' to gymnasium.make")
            return None
        from uas_sep_env.adapters.render import AirspaceRenderer

        if self._renderer is None:
            self._renderer = AirspaceRenderer(self.airspace.scenarios[0], self.layout.sensing_range_m,
                                              human=self.render_mode == "human")
        a = self.airspace
        frame = self._renderer.draw(
            a.scenarios[0], a.position_m[0].cpu().numpy(), a.heading_rad[0].cpu().numpy(),
            a.active[0].cpu().numpy(), self._last_nmac_positions, float(a.time_s[0]),
            int(a.safety.nmac_count[0]),
        )
        return frame if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
