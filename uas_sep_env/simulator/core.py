"""The one batched airspace simulator that every environment adapter drives.

``BatchedAirspace`` advances ``B`` independent episodes of ``N`` flight slots at once on any
torch device. It holds state and orchestrates the pure functions of :mod:`routes`,
:mod:`dynamics`, :mod:`sensing`, :mod:`safety` and :mod:`reward`; it contains no Python loop
over aircraft or pairs (the only loops are over rows being reset, to draw each row's
schedule from that row's own generator).

Step order (time ``t`` to ``t + 1``): flying aircraft apply their speed command and move;
aircraft that reach the end of their route arrive and leave; flights due by ``t + 1``
spawn at their route origin at cruise speed; then geometry, NMACs, rewards and the next
observation are computed from true positions.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch

from uas_sep_env.config import SensingConfig
from uas_sep_env.constants import CRUISE_SPEED_MPS, STEP_S
from uas_sep_env.cost import CostFunction, NMACCost
from uas_sep_env.filters import pair_kernel
from uas_sep_env.filters.pairs import SlotIndex
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.reward import RewardFunction, SeparationReward, StepOutcome, check_per_aircraft_function
from uas_sep_env.rng import MAX_SEED, combine
from uas_sep_env.routes import flight_routes, position_and_heading
from uas_sep_env.scenario import Scenario
from uas_sep_env.simulator import motion_kernel, outcome_kernel
from uas_sep_env.simulator.aircraft_kernel import AircraftErrors
from uas_sep_env.simulator.buffers import RecycledBuffers
from uas_sep_env.simulator.dynamics import action_to_speed_change, next_speed
from uas_sep_env.simulator.host_state import (
    HostBacked,
    assign,
    host_array,
    host_arrays,
    picklable_state,
    set_host_arrays,
)
from uas_sep_env.simulator.planned_sensing import PlannedSensing
from uas_sep_env.simulator.safety import NMACEvents, SafetyTracker
from uas_sep_env.simulator.schedule import sample_spawn_times
from uas_sep_env.simulator.sensing import SensedTraffic, resolve_kernel, sense, sense_arrays
from uas_sep_env.simulator.sensing_filter import SensingPlan
from uas_sep_env.simulator.sensing_kernel import KernelFilters, KernelThreat
from uas_sep_env.validation import check_device
from uas_sep_env.zones import ZoneMap

__all__ = ["BatchedAirspace", "ScenarioSource", "StagePipeline", "StepResult", "check_seed"]

# The state the motion kernel reads, in the order of motion_kernel.advance_rows after the codes.
_MOTION_STATE = ("active", "spawned", "finished", "speed_mps", "along_m", "previous_action", "flight_time_s",
                 "spawn_time_s", "time_s", "speed_changes", "route_length_m", "segments", "segment_end_m",
                 "time_limit_s")

Field = torch.Tensor | np.ndarray  # a StepResult field as given (a CPU NumPy array or a tensor)


_NUMPY_DTYPES = {torch.float32: np.dtype(np.float32), torch.float64: np.dtype(np.float64)}


def check_seed(seed: Any, name: str = "seed") -> int:
    """A seed as an int in ``[0, 2**32)`` (NumPy integers accepted, bools refused).

    Raises:
        TypeError: not an integer.
        ValueError: outside ``[0, 2**32)`` (torch's CPU generator keeps 32 bits; larger
            seeds would silently replay smaller ones).
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise TypeError(f"{name} must be an int, got {type(seed).__name__} {seed!r}")
    seed = int(seed)
    if not 0 <= seed < MAX_SEED:
        raise ValueError(f"{name} must be in [0, 2**32), got {seed} (larger seeds would alias "
                         "smaller ones in torch's 32-bit CPU generator)")
    return seed


@runtime_checkable
class ScenarioSource(Protocol):
    """Draws a scenario per episode (e.g. :class:`~uas_sep_env.scenario_generator.RandomScenarios`).

    Every scenario it draws must have ``n_flights`` flights, at most ``max_segments``
    segments per route and routes no longer than ``max_route_length_m``.
    """

    n_flights: int
    max_segments: int
    max_route_length_m: float

    def sample(self, generator: torch.Generator) -> Scenario: ...


@runtime_checkable
class StagePipeline(Protocol):
    """A stage stack compiled for one simulator (:class:`uas_sep_env.stages.plan.StagePlan`):
    what ``BatchedAirspace(..., stages=...)`` takes, as it takes ``reward_fn``.

    The simulator calls :meth:`attach` once at construction, :meth:`sensing_plan` before every
    sensing pass (the part of the stack its fused pass applies; ``None``: none),
    :meth:`observed` after every step or reset (the rest of the stack, on the rows the pass
    wrote) and :meth:`decide` at the start of every step (the action filters, outermost first).
    """

    def attach(self, airspace: BatchedAirspace) -> None: ...

    def hand(self, stages: Sequence[Any], owner: object | None = None) -> bool: ...

    def sensing_plan(self) -> SensingPlan | None: ...

    def observed(self, result: StepResult, restarted: torch.Tensor | None, partial: bool) -> None: ...

    def decide(self, nominal: torch.Tensor, waiting: torch.Tensor | None
               ) -> tuple[torch.Tensor, dict[str, dict[str, torch.Tensor]]]: ...


class StepResult:
    """What one step (or reset) produced, all on the simulator's device.

    Attributes:
        observation: ``(B, N, layout.size)`` observation rows: the true state, or with
            ``stages``, the stack's output.
        active: ``(B, N)`` bool, aircraft flying after the step (their rows are meaningful).
        reward: ``(B, N)`` per-aircraft reward (zero for aircraft that did not act).
        acted: ``(B, N)`` bool, aircraft that were flying when the action was applied.
        arrived: ``(B, N)`` bool, aircraft that reached their destination this step.
        nmac: the NMACs that began this step (pairs, and a per-aircraft ``(B, N)`` flag).
        nearest_separation_m: ``(B, N)`` true distance to the nearest active aircraft.
        terminated: ``(B,)`` bool, every flight of the episode has arrived.
        truncated: ``(B,)`` bool, time limit reached first.
        cost: ``(B, N)`` per-aircraft safety cost (:mod:`uas_sep_env.cost`).
        intruder_ids: ``(B, N, K)`` long, the flight slot seen in each intruder slot of each
            observation row, ``-1`` for an empty slot.
        reports: With ``stages``: each action filter's report of the step, by ``report_key``
            (``nominal_action``, ``filtered_action``, ``overridden``, ``infeasible``,
            ``(B, N)``; its diagnostics; ``decisions`` ``(B,)``); else empty.
        remote_id: With ``stages``: the Remote ID quantities the stages published, ``(B, N)``
            by name; else empty.

    Every attribute but ``nmac`` is a tensor when read. The fused CPU step passes its kernels'
    NumPy arrays instead; each becomes a tensor (sharing memory) on first read, and
    :func:`uas_sep_env.simulator.host_state.host_array` reads the array without converting.
    """

    observation = HostBacked()
    active = HostBacked()
    reward = HostBacked()
    acted = HostBacked()
    arrived = HostBacked()
    nearest_separation_m = HostBacked()
    terminated = HostBacked()
    truncated = HostBacked()
    cost = HostBacked()
    intruder_ids = HostBacked()

    def __init__(self, *, observation: Field, active: Field, reward: Field, acted: Field, arrived: Field,
                 nmac: NMACEvents, nearest_separation_m: Field, terminated: Field, truncated: Field,
                 cost: Field, intruder_ids: Field) -> None:
        self.nmac = nmac
        self.reports: dict[str, dict[str, torch.Tensor]] = {}
        self.remote_id: dict[str, torch.Tensor] = {}
        fields = {"observation": observation, "active": active, "reward": reward, "acted": acted,
                  "arrived": arrived, "nearest_separation_m": nearest_separation_m,
                  "terminated": terminated, "truncated": truncated, "cost": cost, "intruder_ids": intruder_ids}
        for name, value in fields.items():
            assign(self, name, value)

    def __repr__(self) -> str:
        return f"StepResult(observation {tuple(self.observation.shape)}, {self.nmac.pairs.shape[0]} NMACs)"


class BatchedAirspace:
    """``B`` independent airspace episodes stepped together.

    Args:
        scenario: A fixed :class:`Scenario` (every episode flies it, with a fresh seeded
            spawn schedule) or a :class:`ScenarioSource` (a new scenario per episode).
        num_envs: ``B``.
        sensing: Remote ID sensing parameters.
        reward_fn: Per-aircraft reward; default :class:`SeparationReward`.
        device: Torch device for all state.
        dtype: Floating dtype of state (default float32).
        cost_fn: Per-aircraft safety cost; default :class:`~uas_sep_env.cost.NMACCost`.
        kernel: How the step runs (:data:`uas_sep_env.simulator.sensing.KERNELS`): ``"auto"``
            (default) runs its motion, sensing and safety parts, and the default reward and
            cost, as fused numba kernels on the CPU (:mod:`uas_sep_env.simulator.motion_kernel`,
            :mod:`uas_sep_env.simulator.sensing_kernel`, :mod:`uas_sep_env.simulator.safety_kernel`,
            :mod:`uas_sep_env.simulator.outcome_kernel`) that hand NumPy arrays to each other
            (:mod:`uas_sep_env.simulator.host_state`), and the torch operators elsewhere; ``"torch"``
            / ``"fused"`` force one. Outputs are equal bit for bit.
        stages: The stage stack the simulator runs (``StagePlan([threat, *filters])``,
            innermost first; :mod:`uas_sep_env.stages.plan`): the plan is made once, here;
            every step and reset returns the stack's observation rows, and ``step`` applies
            its action filters to the codes it is given (reports in
            :attr:`StepResult.reports`). The true state is never touched.

    **Seeds.** Row ``b`` has a seed (``b`` until :meth:`seed` is called) and counts its
    episodes since it was seeded; :meth:`episode_keys` hashes the two into a 64-bit key per
    row that stages (threat models, filters) derive their random numbers from, so every
    random draw of an episode follows from the env seed alone.

    **Stages in the sensing pass.** The stage plan's leading threat and safety filters with a
    sensing form (:class:`~uas_sep_env.simulator.sensing_threat.SensingThreat`,
    :class:`~uas_sep_env.simulator.sensing_filter.SensingFilter`) run inside the fused sensing pass,
    which then writes :attr:`observation` already degraded (and filtered) and leaves the
    action filters' assessments (:meth:`assessment`), equal bit for bit to the stages applied
    afterwards, at a fraction of the cost. Wrappers directly on an env hand their stages to
    the plan when they are built (:meth:`hand_stages`). The state itself (positions, speeds,
    separations, NMACs) is never touched.

    ``last_nmac`` holds the :class:`~uas_sep_env.simulator.safety.NMACEvents` that began in the last
    :meth:`step` (empty after :meth:`reset`), for recorders such as the encounter forensics.
    """

    # State the fused kernels read and write as NumPy arrays (uas_sep_env.simulator.host_state).
    segments = HostBacked()
    segment_end_m = HostBacked()
    route_length_m = HostBacked()
    time_limit_s = HostBacked()
    time_s = HostBacked()
    spawn_time_s = HostBacked()
    along_m = HostBacked()
    speed_mps = HostBacked()
    heading_rad = HostBacked()
    position_m = HostBacked()
    previous_action = HostBacked()
    spawned = HostBacked()
    active = HostBacked()
    finished = HostBacked()
    flight_time_s = HostBacked()
    speed_changes = HostBacked()
    observation = HostBacked()
    intruder_ids = HostBacked()

    def __init__(self, scenario: Scenario | ScenarioSource, num_envs: int = 1,
                 sensing: SensingConfig | None = None, reward_fn: RewardFunction | None = None,
                 device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32,
                 cost_fn: CostFunction | None = None, kernel: str = "auto",
                 stages: StagePipeline | None = None) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        if not isinstance(scenario, Scenario | ScenarioSource):
            raise TypeError(f"scenario must be a Scenario or a ScenarioSource, got {type(scenario).__name__}")
        self.sensing = sensing if sensing is not None else SensingConfig()
        if not isinstance(self.sensing, SensingConfig):
            raise TypeError(f"sensing must be a SensingConfig, got {type(self.sensing).__name__}")
        self.reward_fn: RewardFunction = reward_fn if reward_fn is not None else SeparationReward()
        self.cost_fn: CostFunction = cost_fn if cost_fn is not None else NMACCost()
        self.device = check_device(device)  # one clear line here, not a torch error in reward_fn's probe
        self.dtype = dtype
        self.kernel = resolve_kernel(kernel, self.device)
        self._outcome_coefficients = (outcome_kernel.coefficients(self.reward_fn, self.cost_fn, dtype)
                                      if self.kernel == "fused" else None)
        self.num_envs = num_envs
        self._fixed = scenario if isinstance(scenario, Scenario) else None
        self._source = None if isinstance(scenario, Scenario) else scenario
        if self._fixed is not None:
            n, segs, max_len = self._fixed.n_flights, self._fixed.max_waypoints - 1, self._fixed.max_route_length_m
        else:
            n, segs, max_len = scenario.n_flights, scenario.max_segments, scenario.max_route_length_m
        self.n_flights = n
        self.n_segments = segs
        self.layout = ObservationLayout(
            num_intruders=self.sensing.num_intruders,
            sensing_range_m=float(self.sensing.sensing_range_m),
            max_distance_to_goal_m=float(max_len),
        )
        check_per_aircraft_function(self.reward_fn, "reward_fn", num_envs, n, self.device, dtype)
        check_per_aircraft_function(self.cost_fn, "cost_fn", num_envs, n, self.device, dtype)
        self.scenarios: list[Scenario | None] = [self._fixed] * num_envs
        self._generators = [torch.Generator() for _ in range(num_envs)]
        for b, g in enumerate(self._generators):
            g.manual_seed(b)
        self.row_seed = torch.arange(num_envs, dtype=torch.long)
        self.episode_index = torch.full((num_envs,), -1, dtype=torch.long)
        self._episode_keys: torch.Tensor | None = None
        self._allocate()
        if self._fixed is not None:
            self._write_routes(torch.ones(num_envs, dtype=torch.bool), [self._fixed] * num_envs)
        self._needs_reset = True
        if stages is not None and not isinstance(stages, StagePipeline):
            raise TypeError("stages must be a compiled stage stack, uas_sep_env.stages.plan.StagePlan([...]), "
                            f"got {type(stages).__name__}")
        self.stages = stages
        if stages is not None:
            stages.attach(self)

    def __getstate__(self) -> dict[str, Any]:
        return picklable_state(self.__dict__)

    # ------------------------------------------------------------------ state
    def _allocate(self) -> None:
        b, n, s = self.num_envs, self.n_flights, self.n_segments
        kw = {"device": self.device, "dtype": self.dtype}
        self.segments = torch.zeros(b, n, s, 6, **kw)
        self.segment_end_m = torch.zeros(b, n, s, **kw)
        self.route_length_m = torch.ones(b, n, **kw)
        self.route_index = torch.zeros(b, n, dtype=torch.long, device=self.device)
        self.time_limit_s = torch.zeros(b, **kw)
        self.time_s = torch.zeros(b, **kw)
        self.spawn_time_s = torch.zeros(b, n, **kw)
        self.along_m = torch.zeros(b, n, **kw)
        self.speed_mps = torch.zeros(b, n, **kw)
        self.heading_rad = torch.zeros(b, n, **kw)
        self.position_m = torch.zeros(b, n, 2, **kw)
        self.previous_action = torch.zeros(b, n, **kw)
        self.spawned = torch.zeros(b, n, dtype=torch.bool, device=self.device)
        self.active = torch.zeros(b, n, dtype=torch.bool, device=self.device)
        self.finished = torch.zeros(b, n, dtype=torch.bool, device=self.device)
        self.flight_time_s = torch.zeros(b, n, **kw)
        self.speed_changes = torch.zeros(b, dtype=torch.long, device=self.device)
        self.episode_cost = torch.zeros(b, **kw)
        self.safety = SafetyTracker(b, n, float(self.sensing.sensing_range_m), self.device, self.dtype,
                                    kernel=self.kernel)
        self.observation = torch.zeros(b, n, self.layout.size, **kw)
        self.nearest_separation_m = torch.full((b, n), float("inf"), **kw)
        self.intruder_ids = torch.full((b, n, self.sensing.num_intruders), -1, dtype=torch.long,
                                       device=self.device)
        self._slot_index: SlotIndex | None = None
        # The filled intruder slots (row, owner, rank) of the last step's sensing (tensors, or
        # the fused kernel's arrays with their flat row), from which slot_index() is built.
        self._kept: tuple[torch.Tensor | np.ndarray, ...] | None = None
        self._zone_map: ZoneMap | None | bool = False  # False: not computed for these scenarios
        self._buffers = RecycledBuffers()
        self._assessment_buffers = RecycledBuffers()  # the sensing filters' assessments (handed out)
        # The part of the stage plan the sensing pass applies, and the assessments it left.
        self._planned = PlannedSensing(b, n)
        self.last_nmac = NMACEvents(torch.zeros(0, 3, dtype=torch.long, device=self.device),
                                    torch.zeros_like(self.active))

    def _write_routes(self, rows: torch.Tensor, scenarios: Sequence[Scenario]) -> None:
        index = torch.nonzero(rows).flatten().tolist()
        for b, scenario in zip(index, scenarios, strict=True):
            if scenario.n_flights != self.n_flights:
                raise ValueError(f"scenario {scenario.name!r} has {scenario.n_flights} flights; "
                                 f"this simulator has {self.n_flights} slots")
            table = flight_routes(scenario, self.n_segments, self.dtype)
            self.segments[b] = table.segments.to(self.device)
            self.segment_end_m[b] = table.segment_end_m.to(self.device)
            self.route_length_m[b] = table.length_m.to(self.device)
            self.route_index[b] = table.route_index.to(self.device)
            self.time_limit_s[b] = float(scenario.time_limit_s)
            self.scenarios[b] = scenario
        self._zone_map = False

    # ------------------------------------------------------------------ seeding and reset
    def seed(self, seed: int | Sequence[int]) -> None:
        """Seed each row: an int seeds row ``b`` with ``seed + b``; a sequence gives one seed
        per row. Row ``b`` of a batch then replays a single simulator seeded with row ``b``'s
        seed. Seeds are ints in ``[0, 2**32)`` (:data:`uas_sep_env.rng.MAX_SEED`).

        Raises:
            TypeError: a seed that is not an int (bools are not seeds).
            ValueError: a seed outside ``[0, 2**32)`` or the wrong number of seeds.
        """
        if isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            seeds = [int(seed) + b for b in range(self.num_envs)]
        else:
            seeds = list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(f"seed needs {self.num_envs} values, got {len(seeds)}")
        for b, s in enumerate(seeds):
            self.seed_row(b, s)
        self._needs_reset = True

    def seed_row(self, row: int, seed: int) -> None:
        """Seed one row (its traffic generator and its episode keys)."""
        seed = check_seed(seed)
        self._generators[row].manual_seed(seed)
        self.row_seed[row] = seed
        self.episode_index[row] = -1
        self._episode_keys = None

    def episode_keys(self) -> torch.Tensor:
        """``(B,)`` int64 key of each row's current episode, ``hash(row seed, episode
        index)``, on the simulator's device (see the class docstring)."""
        if self._episode_keys is None:
            self._episode_keys = combine(self.row_seed, self.episode_index).to(self.device)
        return self._episode_keys

    def zone_map(self) -> ZoneMap | None:
        """The GNSS degradation zones of each row's scenario (:meth:`ZoneMap.of`), kept until
        a reset writes new routes; ``None`` when no row has a zone."""
        if self._zone_map is False:
            self._zone_map = ZoneMap.of(self.scenarios)
        return self._zone_map  # type: ignore[return-value]

    def slot_index(self) -> SlotIndex:
        """The intruder slots that hold an aircraft, sorted by (observation row, slot): the
        core's own pair list, for stages to reuse instead of scanning validity flags (the
        same slots as ``intruder_ids >= 0``)."""
        if self._slot_index is None and self._kept is not None:
            row, own, rank, *flat = (torch.as_tensor(x) for x in self._kept)
            self._slot_index = SlotIndex(flat[0] if flat else row * self.n_flights + own, rank, row)
        elif self._slot_index is None:
            k = self.sensing.num_intruders
            flat = torch.nonzero(self.intruder_ids.reshape(-1) >= 0).squeeze(-1)
            row = torch.div(flat, k, rounding_mode="floor")
            self._slot_index = SlotIndex(row, flat - row * k,
                                         torch.div(row, self.n_flights, rounding_mode="floor"))
        return self._slot_index

    # ------------------------------------------------------------------ stages
    def hand_stages(self, stages: Sequence[Any], owner: object | None = None,
                    plan: StagePipeline | None = None) -> bool:
        """Make ``stages`` (stage objects an adapter directly on this simulator owns, innermost
        first) the stages the simulator runs after the ones it was built with, replacing those
        handed before (:meth:`uas_sep_env.stages.plan.StagePlan.hand`); called when a wrapper
        stack is built, never per step. A change takes effect at the next :meth:`reset` (a
        step before it raises). ``owner``: the object whose stages these are (a TorchRL
        env); another owner's, while it lives, are not replaced (``ValueError``). ``plan``:
        the (empty) plan to start from when the simulator was built without ``stages``.
        Returns whether the plan changed (the plan is :attr:`stages`)."""
        if self.stages is None:
            if plan is None:
                raise ValueError("this simulator was built without stages: pass an empty plan to start from")
            plan.attach(self)
            self.stages = plan
        changed = self.stages.hand(stages, owner)
        if changed:
            self._needs_reset = True
        return changed

    def assessment(self, plan: SensingPlan, position: int) -> tuple[torch.Tensor, torch.Tensor] | None:
        """``(slack (B, N, 3), least barrier (B, N))`` the action filter at ``position`` of
        ``plan`` left in the passes under it (see
        :meth:`uas_sep_env.simulator.planned_sensing.PlannedSensing.assessment`)."""
        kept = self._planned.assessment(plan, position)
        if kept is None:
            return None
        b, n = self.num_envs, self.n_flights
        return kept[0].view(b, n, 3), kept[1].view(b, n)

    def true_observation(self) -> torch.Tensor:
        """``(B, N, F)`` observation rows of the current state without any stage:
        :attr:`observation` itself, or with ``stages``, a fresh sensing pass without them
        (nothing of the simulator changes)."""
        if self.stages is None:
            return self.observation
        return sense(self.layout, *self._sensing_inputs(), self.kernel).observation

    def _sensing_plan(self, index: np.ndarray | None, restarting: bool = False
                      ) -> tuple[KernelThreat | None, KernelFilters | None, AircraftErrors | None]:
        """The plan set, for the batch rows sensed now (``(R,)`` int64, or all; ``restarting``:
        their episodes start now), as the sensing kernel takes it (``(None, None, None)``: the
        truth)."""
        return self._planned.kernel_inputs(index, lambda: host_array(self, "heading_rad"), self._stream_base,
                                           self, restarting)

    def _stream_base(self, salt: int, index: np.ndarray | None) -> np.ndarray:
        """``(R,)`` int64 ``hash(hash(episode key, salt), step)`` of batch rows ``index`` (all
        if ``None``): the stream base a stage with that salt draws from at this step
        (:func:`uas_sep_env.stages.threats._common.stream`)."""
        keys, steps = self.episode_keys().numpy(), host_array(self, "time_s").astype(np.int64)
        if index is not None:
            keys, steps = keys[index], steps[index]
        return pair_kernel.stream_bases(keys, salt, steps)

    def reset(self, rows: torch.Tensor | None = None) -> StepResult:
        """Start new episodes in the rows of the ``(B,)`` bool mask ``rows`` (all if None).

        Each reset row draws its scenario (if random) and spawn schedule from its own
        generator. Returns the current :class:`StepResult` (rows not reset are unchanged;
        with ``stages``, their stage state is restarted for the reset rows only).
        """
        whole = rows is None
        if rows is None:
            rows = torch.ones(self.num_envs, dtype=torch.bool)
        result = self._reset_rows(rows)
        if self.stages is not None:
            self.stages.observed(result, rows.to("cpu"), partial=not whole and not bool(rows.all()))
        return result

    def _refresh_plan(self) -> None:
        """Before a sensing pass with ``stages``: the part of the stack the pass applies (its
        parameters are read every pass, so a ``(B,)`` tensor edited in place is noticed)."""
        if self.stages is not None:
            self._planned.plan = self.stages.sensing_plan()

    def _reset_rows(self, rows: torch.Tensor) -> StepResult:
        """:meth:`reset` of the ``(B,)`` bool mask ``rows``, without the stages after the pass."""
        self._refresh_plan()
        rows_cpu = rows.to("cpu")
        index = torch.nonzero(rows_cpu).flatten().tolist()
        self.episode_index[rows_cpu] += 1
        self._episode_keys = None
        if self._source is not None:
            self._write_routes(rows_cpu, [self._source.sample(self._generators[b]) for b in index])
        times = [
            sample_spawn_times(
                self.route_index[b].cpu(), float(self.scenarios[b].spawn_window_s),
                self.scenarios[b].spawn_gap_s, self._generators[b],
            )
            for b in index
        ]
        rows_dev = rows_cpu.to(self.device)
        # Tensors handed out in earlier StepResults are never written in place.
        self.active, self.spawned = self.active.clone(), self.spawned.clone()
        self.observation = self.observation.clone()
        self.nearest_separation_m = self.nearest_separation_m.clone()
        self.intruder_ids = self.intruder_ids.clone()
        self.position_m, self.heading_rad = self.position_m.clone(), self.heading_rad.clone()
        self.spawn_time_s[rows_dev] = torch.stack(times).to(self.device, self.dtype)
        self.time_s[rows_dev] = 0.0
        self.finished[rows_dev] = False
        self.flight_time_s[rows_dev] = 0.0
        self.speed_changes[rows_dev] = 0
        self.episode_cost[rows_dev] = 0.0
        self.safety.reset(rows_dev)
        spawning = rows_dev.unsqueeze(-1) & (self.spawn_time_s <= 0.0)
        self.spawned[rows_dev] = False
        self.active[rows_dev] = False
        self.previous_action[rows_dev] = 0.0
        self._spawn(spawning)
        self._move_to_along(rows_dev)
        # Observation and safety for the reset rows only.
        row_index = torch.nonzero(rows_dev).flatten()
        sensed = self._sense(row_index, restarting=True)
        self.safety.update(sensed.pairs, rows=row_index, count=False)
        self.observation[row_index] = sensed.observation
        self.nearest_separation_m[row_index] = sensed.nearest_m
        self.intruder_ids[row_index] = sensed.intruder_ids
        self._slot_index = None
        self._kept = None
        self._needs_reset = False
        b, n = self.num_envs, self.n_flights
        zeros = torch.zeros(b, n, dtype=self.dtype, device=self.device)
        falses = torch.zeros(b, dtype=torch.bool, device=self.device)
        no_nmac = NMACEvents(torch.zeros(0, 3, dtype=torch.long, device=self.device),
                             torch.zeros_like(self.active))
        self.last_nmac = no_nmac
        return StepResult(
            observation=self.observation, active=self.active.clone(), reward=zeros,
            acted=torch.zeros_like(self.active), arrived=torch.zeros_like(self.active),
            nmac=no_nmac, nearest_separation_m=self.nearest_separation_m, terminated=falses,
            truncated=falses.clone(), cost=zeros.clone(), intruder_ids=self.intruder_ids,
        )

    def _spawn(self, spawning: torch.Tensor) -> None:
        # Not in place: the previous tensors may have been handed out in a StepResult.
        self.spawned = self.spawned | spawning
        self.active = self.active | spawning
        self.along_m = torch.where(spawning, 0.0, self.along_m)
        self.speed_mps = torch.where(spawning, CRUISE_SPEED_MPS, self.speed_mps)
        self.previous_action = torch.where(spawning, 0.0, self.previous_action)

    def _move_to_along(self, rows: torch.Tensor | None = None) -> None:
        along = torch.minimum(self.along_m, self.route_length_m)
        if rows is None:
            self.position_m, self.heading_rad = position_and_heading(
                self.segments, self.segment_end_m, along)
        else:
            pos, hdg = position_and_heading(self.segments[rows], self.segment_end_m[rows], along[rows])
            self.position_m[rows] = pos
            self.heading_rad[rows] = hdg

    def _sensing_inputs(self, rows: torch.Tensor | None = None
                        ) -> tuple[torch.Tensor, torch.Tensor, tuple[torch.Tensor, ...]]:
        """``(position, active, own)`` of the rows ``rows`` (``(R,)`` long) or all rows, as
        :func:`uas_sep_env.simulator.sensing.sense` takes them, from the current true state."""
        def pick(x: torch.Tensor) -> torch.Tensor:
            return x if rows is None else x[rows]

        length = pick(self.route_length_m)
        to_goal = length - torch.minimum(pick(self.along_m), length)
        own = (pick(self.speed_mps), pick(self.heading_rad), to_goal, pick(self.previous_action))
        return pick(self.position_m), pick(self.active), own

    def _sense(self, rows: torch.Tensor | None = None, restarting: bool = False) -> SensedTraffic:
        """The sensing pass (:func:`uas_sep_env.simulator.sensing.sense`) over the rows ``rows``
        (``(R,)`` long) or all rows (``restarting``: their episodes start now), under the
        sensing threat set (if any)."""
        # Whole-batch observations come from recycled storage (never one still referenced).
        buffers = self._buffers if rows is None else None
        index = None if rows is None else rows.cpu().numpy()
        threat, filters, aircraft = self._sensing_plan(index, restarting)
        sensed = sense(self.layout, *self._sensing_inputs(rows), self.kernel, buffers, threat, filters, aircraft)
        self._planned.keep_assessment(index, sensed.assessed)
        return sensed

    # ------------------------------------------------------------------ step
    def step(self, action_code: torch.Tensor, restart: torch.Tensor | None = None) -> StepResult:
        """Advance every row one second.

        Args:
            action_code: ``(B, N)`` integer codes in {0, 1, 2} (decelerate, hold,
                accelerate) on this device; entries of aircraft not flying are ignored.
                Validation is the adapters' job (see :mod:`uas_sep_env.validation`). With
                ``stages``, the codes the policy chose: the action filters decide what flies.
            restart: ``(B,)`` bool rows that start a new episode after this step (a vector
                env's autoreset: their action is no decision). The result's ``observation``,
                ``active``, ``intruder_ids`` and ``nearest_separation_m`` are then theirs
                after the reset; its other fields are the step's.
        """
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        waiting = None if restart is None or not bool(restart.any()) else restart.to("cpu")
        reports: dict[str, dict[str, torch.Tensor]] = {}
        if self.stages is not None:
            action_code, reports = self.stages.decide(action_code, waiting)
        self._refresh_plan()
        result = self._step_fused(action_code) if self.kernel == "fused" else self._step_torch(action_code)
        if waiting is not None:
            after = self._reset_rows(waiting)
            for name in ("observation", "active", "intruder_ids", "nearest_separation_m"):
                assign(result, name, getattr(after, name))
        if self.stages is not None:
            self.stages.observed(result, waiting, partial=False)
            result.reports = reports
        return result

    def _step_torch(self, action_code: torch.Tensor) -> StepResult:
        """:meth:`step` with torch operators (any device)."""
        acted, change, speed, arrived = self._advance_torch(action_code)
        sensed = self._sense()
        nmac = self.safety.update(sensed.pairs)
        self.last_nmac = nmac
        self.observation, self.nearest_separation_m = sensed.observation, sensed.nearest_m
        self.intruder_ids = sensed.intruder_ids
        self._slot_index, self._kept = None, (sensed.kept_row, sensed.kept_own_slot, sensed.kept_rank)
        outcome = StepOutcome(
            nearest_separation_m=self.nearest_separation_m, speed_change=change, acted=acted,
            speed_mps=speed, nmac_started=nmac.per_aircraft, arrived=arrived,
            nmac_started_count=nmac.count,
        )
        reward = self.reward_fn(outcome)
        cost = self.cost_fn(outcome)
        self.episode_cost += cost.sum(-1)
        terminated = self.finished.all(-1)
        truncated = (self.time_s >= self.time_limit_s) & ~terminated
        return StepResult(
            observation=self.observation, active=self.active, reward=reward, acted=acted,
            arrived=arrived, nmac=nmac, nearest_separation_m=self.nearest_separation_m,
            terminated=terminated, truncated=truncated, cost=cost, intruder_ids=self.intruder_ids,
        )

    def _advance_torch(self, action_code: torch.Tensor
                       ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """The motion half of :meth:`step` with torch operators: speed law, move, arrivals,
        spawns, route geometry. Returns ``(acted, speed change, speed before spawns,
        arrived)``."""
        acted = self.active
        change = action_to_speed_change(torch.where(acted, action_code, 1), self.dtype)  # 0 if not flying
        # Speeds of aircraft not flying are never observed (reset at spawn), so the envelope
        # clamp can run over every slot.
        speed = next_speed(self.speed_mps, change)
        along = torch.addcmul(self.along_m, speed, acted.to(self.dtype), value=STEP_S)
        arrived = acted & (along >= self.route_length_m)
        self.time_s += STEP_S
        if bool(arrived.any()):
            overshoot_s = (along - self.route_length_m) / speed
            flight_time = self.time_s.unsqueeze(-1) - self.spawn_time_s - overshoot_s
            self.flight_time_s = torch.where(arrived, flight_time, self.flight_time_s)
            self.active = acted & ~arrived
            self.finished = self.finished | arrived
        else:
            self.active = acted
        self.speed_changes += torch.count_nonzero(change, dim=-1)
        self.speed_mps, self.along_m, self.previous_action = speed, along, change
        due = self.spawn_time_s <= self.time_s.unsqueeze(-1)
        spawning = due & ~self.spawned
        if bool(spawning.any()):
            self._spawn(spawning)
        self._move_to_along()
        return acted, change, speed, arrived

    def _step_fused(self, action_code: torch.Tensor) -> StepResult:
        """:meth:`step` as the fused CPU kernels (motion, sensing, safety, and for the default
        reward and cost functions the outcome), with NumPy arrays passed between them; equal
        outputs."""
        acted_array = host_array(self, "active")
        codes = action_code if action_code.dtype == torch.int64 else action_code.long()
        (change, speed, speed_after, along, arrived, active, spawned, finished, flight_time, previous,
         position, heading, to_goal, terminated, truncated) = motion_kernel.advance_rows(
            codes.contiguous().numpy(), *host_arrays(self, _MOTION_STATE))
        set_host_arrays(self, {"speed_mps": speed_after, "along_m": along, "active": active, "spawned": spawned,
                               "finished": finished, "flight_time_s": flight_time, "previous_action": previous,
                               "position_m": position, "heading_rad": heading})
        threat, filters, aircraft = self._sensing_plan(None)
        sensed = sense_arrays(self.layout, position, active, speed_after, heading, to_goal, previous,
                              self._buffers, threat, filters, self._assessment_buffers, aircraft)
        self._planned.keep_assessment(None, sensed.assessed)
        nmac, nmac_started, nmac_count = self.safety.update_arrays(*sensed.pairs[:4])
        self.last_nmac = nmac
        assign(self, "observation", sensed.observation)
        assign(self, "intruder_ids", sensed.intruder_ids)
        self.nearest_separation_m = sensed.nearest_m
        self._slot_index, self._kept = None, sensed.kept
        nearest = sensed.nearest_m
        if self._outcome_coefficients is not None:
            reward, cost, any_cost = outcome_kernel.reward_and_cost(
                self._outcome_coefficients, nearest.numpy(), change, acted_array, speed, nmac_started,
                nmac_count, arrived)
        else:
            outcome = StepOutcome(
                nearest_separation_m=nearest, speed_change=torch.from_numpy(change),
                acted=torch.from_numpy(acted_array),
                speed_mps=torch.from_numpy(speed), nmac_started=nmac.per_aircraft,
                arrived=torch.from_numpy(arrived), nmac_started_count=nmac.count,
            )
            reward, cost = self.reward_fn(outcome), self.cost_fn(outcome)
            any_cost = True
        if any_cost:  # a sum of +0.0 costs adds nothing (the tally is never -0.0)
            self.episode_cost += torch.as_tensor(cost).sum(-1)
        return StepResult(
            observation=sensed.observation, active=active, reward=reward, acted=acted_array, arrived=arrived,
            nmac=nmac, nearest_separation_m=nearest, terminated=terminated, truncated=truncated, cost=cost,
            intruder_ids=sensed.intruder_ids,
        )

    # ------------------------------------------------------------------ statistics
    def nominal_flight_time_s(self) -> torch.Tensor:
        """``(B, N)`` time to fly each slot's route at cruise speed."""
        return self.route_length_m / CRUISE_SPEED_MPS

    def episode_stats(self, rows: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Running statistics of each row's current episode, ``(B,)`` tensors (``(R,)`` for
        the ``(R,)`` long batch rows ``rows``: loggers that report the few rows whose episode
        just ended skip the reductions over every other row's ``(N, N)`` pair table).

        * ``nmac_count``: NMACs (pairs entering < 100 m), each encounter once;
        * ``mean_min_separation_m``: mean over encounters (pairs ever within sensing range)
          of their minimum separation, NaN if none;
        * ``flights_completed`` / ``flights_total``;
        * ``mean_flight_time_s``, ``mean_delay_s``, ``mean_delay_fraction``: over completed
          flights; delay is flight time minus the time at cruise along the same route;
        * ``speed_changes``: non-hold commands applied;
        * ``episode_cost``: sum of every aircraft's safety cost (the NMAC count under the
          default :class:`~uas_sep_env.cost.NMACCost`);
        * ``time_s``: episode time.
        """
        def pick(x: torch.Tensor) -> torch.Tensor:
            return x.clone() if rows is None else x[rows]

        done = pick(self.finished)
        count = done.sum(-1)
        denom = count.clamp(min=1).to(self.dtype)
        nominal = pick(self.route_length_m) / CRUISE_SPEED_MPS
        flight_time = pick(self.flight_time_s)
        delay = torch.where(done, flight_time - nominal, 0.0)
        nan = torch.full_like(denom, float("nan"))
        has = count > 0
        return {
            "nmac_count": pick(self.safety.nmac_count),
            "mean_min_separation_m": self.safety.mean_min_separation_m(rows),
            "flights_completed": count,
            "flights_total": torch.full_like(count, self.n_flights),
            "mean_flight_time_s": torch.where(has, torch.where(done, flight_time, 0.0).sum(-1) / denom, nan),
            "mean_delay_s": torch.where(has, delay.sum(-1) / denom, nan),
            "mean_delay_fraction": torch.where(has, (delay / nominal).sum(-1) / denom, nan),
            "speed_changes": pick(self.speed_changes),
            "episode_cost": pick(self.episode_cost),
            "time_s": pick(self.time_s),
        }
