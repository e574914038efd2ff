"""Native batched TorchRL environment over :class:`~uas_sep_env.simulator.core.BatchedAirspace`."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from uas_sep_env.cost import CostFunction
from uas_sep_env.keys import ACTION_KEY, AGENTS, EPISODE_END_KEYS, INFO
from uas_sep_env.reward import RewardFunction
from uas_sep_env.rng import MAX_SEED
from uas_sep_env.scenario import Scenario
from uas_sep_env.simulator.core import ScenarioSource, StepResult
from uas_sep_env.stages.base import ActionStage, ObservationStage, Stage
from uas_sep_env.stages.plan import StagePlan
from uas_sep_env.validation import check_action_codes

from ._build import make_airspace
from ._keywords import reject_unknown_keywords

__all__ = ["UASSepTorchEnv"]


def _stage_specs(plan: StagePlan, b: int, n: int, dev: torch.device) -> dict[str, Composite]:
    """The ``("agents", "info")`` specs of ``plan``'s reports and Remote ID quantities, as
    the stage transforms declare them."""
    specs: dict[str, Composite] = {}
    remote = {name: Unbounded(shape=(b, n, 1), dtype=torch.float32, device=dev)
              for stage in plan.stages if isinstance(stage, ObservationStage) for name in stage.broadcast_fields}
    if remote:
        specs["remote_id"] = Composite(remote, shape=(b, n), device=dev)
    for stage in plan.stages:
        if isinstance(stage, ActionStage):
            specs[stage.report_key] = Composite(
                slack=Unbounded(shape=(b, n, 3), dtype=torch.float32, device=dev),
                **{name: Unbounded(shape=(b, n, 1), dtype=torch.float32, device=dev) for name in stage.extra_fields},
                nominal_action=Categorical(3, shape=(b, n), dtype=torch.int64, device=dev),
                filtered_action=Categorical(3, shape=(b, n), dtype=torch.int64, device=dev),
                overridden=Binary(n=1, shape=(b, n, 1), dtype=torch.bool, device=dev),
                infeasible=Binary(n=1, shape=(b, n, 1), dtype=torch.bool, device=dev),
                shape=(b, n), device=dev)
    return specs


def _stage_entries(plan: StagePlan, result: StepResult, stepped: bool, shape: tuple[int, int],
                   device: torch.device | None) -> dict[str, Any]:
    """``("agents", "info")`` entries of ``plan`` for ``result``: Remote ID quantities, each
    action filter's assessment of the new observation and its decision of this step
    (``stepped``; a reset holds: hold, not overridden, feasible), as tensordicts on the env's
    ``device`` (one without a device would be moved there, at a cost, when nested)."""
    entries: dict[str, Any] = {}
    if result.remote_id:
        entries["remote_id"] = TensorDict({k: v.reshape(*shape, 1) for k, v in result.remote_id.items()},
                                          batch_size=shape, device=device)
    for key, assessment in plan.assessments().items():
        group = {"slack": assessment.slack.reshape(*shape, 3),
                 **{k: v.reshape(*shape, 1) for k, v in assessment.extras.items()}}
        if stepped:
            report = result.reports[key]
            group.update(nominal_action=report["nominal_action"], filtered_action=report["filtered_action"],
                         overridden=report["overridden"].unsqueeze(-1), infeasible=report["infeasible"].unsqueeze(-1))
        else:
            device = assessment.slack.device
            hold = torch.ones(shape, dtype=torch.long, device=device)
            no = torch.zeros((*shape, 1), dtype=torch.bool, device=device)
            group.update(nominal_action=hold, filtered_action=hold.clone(), overridden=no, infeasible=no.clone())
        entries[key] = TensorDict(group, batch_size=shape, device=device)
    return entries


@dataclass(frozen=True)
class _EndMetrics:
    """The end-of-episode metrics one output reported: which rows were terminated then, in
    which episode (``BatchedAirspace.episode_index``), and the ``(B,)`` values."""

    terminated: torch.Tensor
    episode: torch.Tensor
    values: dict[str, torch.Tensor]


class UASSepTorchEnv(EnvBase):
    """``B`` airspaces stepped together as one TorchRL env with batch size ``[B]``.

    Keys (``N`` flight slots, ``F`` features, ``K`` intruder slots; names in
    :mod:`uas_sep_env.keys`; see :class:`~uas_sep_env.layout.ObservationLayout`):

    * policy inputs: ``("agents", "observation")`` ``(B, N, F)`` float, physical units, and
      ``("agents", "active")`` ``(B, N, 1)`` bool, aircraft flying (only their rows, actions
      and rewards mean anything; use it as the loss mask);
    * ``("agents", "action")`` ``(B, N)`` int64 codes {0, 1, 2} = decelerate, hold, accelerate;
    * reward spec: ``("next", "agents", "reward")`` and ``("next", "agents", "cost")``
      ``(B, N, 1)`` (zero for aircraft that did not act; cost: :mod:`uas_sep_env.cost`);
    * truth, never a policy input, under ``("agents", "info")``: ``done`` / ``terminated``
      ``(B, N, 1)`` bool -- the aircraft arrived this step (``terminated``), or that or the
      episode ended (``done``); per-aircraft *observations* for value targets (GAE's
      ``done``/``terminated`` keys), not env done keys, so an arrival never resets the batch
      row --; ``nmac`` ``(B, N, 1)`` an NMAC of this aircraft began; ``intruder_ids``
      ``(B, N, K)`` int64 flight slot in each intruder slot (-1 empty);
      ``nearest_separation_m`` ``(B, N, 1)``; stage reports (e.g. ``("agents", "info",
      "cbf", ...)``) are added by the stage transforms;
    * episode statistics under the root ``"info"`` group, ``(B,)``: running ``nmac_count``,
      ``flights_completed``, ``episode_cost`` (int64 / float) and ``time_s``; and, at the
      step an episode ends (NaN otherwise), ``mean_min_separation_m``,
      ``completed_fraction``, ``mean_delay_s``, ``mean_delay_fraction`` -- so they survive a
      collector's auto-reset in that step's ``"next"``;
    * root ``done`` / ``terminated`` / ``truncated`` ``(B, 1)``: every flight arrived /
      time limit.

    A consumer that takes ``observation_spec["agents"]`` minus ``("agents", "info")``
    (BenchMARL's task pattern) gets exactly the policy inputs.

    Row ``b`` is seeded with ``seed + b`` by :meth:`set_seed` (seeds in ``[0, 2**32)``), so
    it replays a :class:`~uas_sep_env.adapters.envs.gym_env.UASSepEnv` reset with that seed. Partial
    resets (``"_reset"`` entries, as collectors send) restart only the selected rows.

    Args:
        num_envs: ``B``.
        scenario, sensing_range_m, num_intruders, reward_fn, cost_fn, kernel: as for
            ``UASSep-v0``.
        device: Where state and outputs live (CPU or CUDA).
        validate_actions: Check action dtype, shape and range each step (default True).
        seed: Optional seed applied at construction.
        stages: A threat model and safety filters the simulator runs itself, innermost first
            (:mod:`uas_sep_env.stages.plan`): the observation spec is widened by their
            margins; each action filter filters ``("agents", "action")`` and reports under
            ``("agents", "info", report_key, ...)`` as its ``StageTransform`` does (``slack``
            and diagnostics at observation time; ``nominal_action``, ``filtered_action``,
            ``overridden``, ``infeasible`` in ``"next"``); published Remote ID quantities
            go to ``("agents", "info", "remote_id", name)``.
    """

    batch_locked = True

    def __init__(self, num_envs: int = 1, scenario: Scenario | ScenarioSource | str | Path | None = None,
                 sensing_range_m: float = 750.0, num_intruders: int = 8,
                 reward_fn: RewardFunction | None = None, device: torch.device | str = "cpu",
                 validate_actions: bool = True, seed: int | None = None,
                 cost_fn: CostFunction | None = None, kernel: str = "auto",
                 stages: StagePlan | Sequence[Stage] | None = None, **unknown: Any) -> None:
        reject_unknown_keywords(type(self), unknown, "torchrl")  # R=..., R_max=...: name the transform
        airspace = make_airspace(scenario, num_envs, sensing_range_m, num_intruders, reward_fn, device,
                                 cost_fn=cost_fn, kernel=kernel, stages=stages)
        super().__init__(device=airspace.device, batch_size=torch.Size([num_envs]))
        self.airspace = airspace
        self.layout = airspace.layout
        self.n_flights = airspace.n_flights
        self.validate_actions = validate_actions
        self._last_final: _EndMetrics | None = None
        self._make_specs()
        if seed is not None:
            self.set_seed(seed)

    def _make_specs(self) -> None:
        b, n, f, k = self.batch_size[0], self.n_flights, self.layout.size, self.layout.num_intruders
        dev = self.device
        plan = self.airspace.stages
        low, high = (torch.as_tensor(x, device=dev) for x in (self.layout if plan is None else plan.layout).bounds())
        flag = Binary(n=1, shape=(b, n, 1), dtype=torch.bool, device=dev)
        per_row = {name: Unbounded(shape=(b,), dtype=torch.float32, device=dev)
                   for name in ("time_s", "episode_cost", *EPISODE_END_KEYS)}
        self.observation_spec = Composite(
            agents=Composite(
                observation=Bounded(low.expand(b, n, f), high.expand(b, n, f), shape=(b, n, f),
                                    dtype=torch.float32, device=dev),
                active=flag.clone(),
                info=Composite(
                    done=flag.clone(), terminated=flag.clone(), nmac=flag.clone(),
                    intruder_ids=Bounded(-1, n - 1, shape=(b, n, k), dtype=torch.int64, device=dev),
                    nearest_separation_m=Unbounded(shape=(b, n, 1), dtype=torch.float32, device=dev),
                    **({} if plan is None else _stage_specs(plan, b, n, dev)),
                    shape=(b, n), device=dev,
                ),
                shape=(b, n), device=dev,
            ),
            info=Composite(
                nmac_count=Unbounded(shape=(b,), dtype=torch.int64, device=dev),
                flights_completed=Unbounded(shape=(b,), dtype=torch.int64, device=dev),
                **per_row, shape=(b,), device=dev,
            ),
            shape=(b,), device=dev,
        )
        self.action_spec = Composite(
            agents=Composite(action=Categorical(3, shape=(b, n), dtype=torch.int64, device=dev),
                             shape=(b, n), device=dev),
            shape=(b,), device=dev,
        )
        self.reward_spec = Composite(
            agents=Composite(reward=Unbounded(shape=(b, n, 1), device=dev),
                             cost=Unbounded(shape=(b, n, 1), device=dev), shape=(b, n), device=dev),
            shape=(b,), device=dev,
        )
        done = Binary(n=1, shape=(b, 1), dtype=torch.bool, device=dev)
        self.done_spec = Composite(done=done.clone(), terminated=done.clone(),
                                   truncated=done.clone(), shape=(b,), device=dev)

    def _episode_info(self, terminated: torch.Tensor, truncated: torch.Tensor) -> dict[str, torch.Tensor]:
        """The root ``"info"`` entries: running counters, and end-of-episode metrics for the
        rows that ended (``terminated | truncated``, ``(B,)`` bool).

        The metrics reduce each row's ``(N, N)`` pair table, so they are computed only for
        rows that ended: at the step they end, and again while a truncated row keeps
        stepping. A row kept stepping after every flight arrived (as the episode runner's
        finished rows are) is frozen -- nothing flies -- so it reports the values it reported
        one step earlier in the same episode (``BatchedAirspace.episode_index`` unchanged).
        """
        a = self.airspace
        out = {"nmac_count": a.safety.nmac_count.clone(), "flights_completed": a.finished.sum(-1),
               "time_s": a.time_s.clone(), "episode_cost": a.episode_cost.clone()}
        ended = terminated | truncated
        nan = torch.full_like(a.time_s, math.nan)
        episode = a.episode_index.to(ended.device)
        last = self._last_final
        keep = terminated & last.terminated & (episode == last.episode) if last is not None else None
        if not bool(ended.any()):
            final = {k: nan.clone() for k in EPISODE_END_KEYS}
        else:
            fresh = ended if keep is None else ended & ~keep
            final = {k: nan.clone() if keep is None else torch.where(keep, last.values[k], nan)
                     for k in EPISODE_END_KEYS}
            if bool(fresh.any()):
                index = torch.nonzero(fresh).squeeze(-1)
                stats = a.episode_stats(index)  # the ended rows only
                completed = stats["flights_completed"].to(nan.dtype) / stats["flights_total"].to(nan.dtype)
                fresh_values = {"mean_min_separation_m": stats["mean_min_separation_m"],
                                "completed_fraction": completed, "mean_delay_s": stats["mean_delay_s"],
                                "mean_delay_fraction": stats["mean_delay_fraction"]}
                for k, v in fresh_values.items():
                    final[k].index_put_((index,), v.to(nan.dtype))
        self._last_final = _EndMetrics(terminated.clone(), episode.clone(),
                                       {k: v.clone() for k, v in final.items()})
        out.update(final)
        return out

    def _output(self, result: StepResult, with_reward: bool) -> TensorDict:
        b, n = self.batch_size[0], self.n_flights
        terminated = result.terminated.unsqueeze(-1)
        truncated = result.truncated.unsqueeze(-1)
        done = terminated | truncated
        arrived = result.arrived.unsqueeze(-1)
        info = {
            "terminated": arrived | terminated.unsqueeze(-1),
            "done": arrived | done.unsqueeze(-1),
            "nmac": result.nmac.per_aircraft.unsqueeze(-1),
            "intruder_ids": result.intruder_ids,
            "nearest_separation_m": result.nearest_separation_m.unsqueeze(-1),
        }
        plan = self.airspace.stages
        if plan is not None:
            info.update(_stage_entries(plan, result, with_reward, (b, n), self.device))
        observation = result.observation
        if plan is not None and plan.keeps_output:
            # The stages' own output, which they keep for a partial reset: transforms above
            # may write into the tensor they receive.
            observation = observation.clone()
        agents: dict[str, object] = {
            "observation": observation,
            "active": result.active.unsqueeze(-1),
            "info": TensorDict(info, batch_size=(b, n), device=self.device),
        }
        if with_reward:
            agents["reward"] = result.reward.unsqueeze(-1)
            agents["cost"] = result.cost.unsqueeze(-1)
        return TensorDict(
            {
                AGENTS: TensorDict(agents, batch_size=(b, n), device=self.device),
                INFO: TensorDict(self._episode_info(result.terminated, result.truncated), batch_size=(b,),
                                 device=self.device),
                "done": done, "terminated": terminated, "truncated": truncated,
            },
            batch_size=(b,), device=self.device,
        )

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        rows = None
        if tensordict is not None and "_reset" in tensordict.keys():
            rows = tensordict.get("_reset").reshape(self.batch_size[0])
        result = self.airspace.reset(rows)
        return self._output(result, with_reward=False)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(ACTION_KEY)
        if self.validate_actions:
            check_action_codes(action, (self.batch_size[0], self.n_flights), name="('agents', 'action')")
        result = self.airspace.step(action)
        return self._output(result, with_reward=True)

    def render(self, row: int = 0) -> np.ndarray:
        """One ``(H, W, 3)`` uint8 frame of batch row ``row`` (routes, zones, aircraft with
        headings, sensing ranges, the NMACs that began in the last step), for video loggers
        (e.g. TorchRL's ``PixelRenderTransform`` / ``VideoRecorder``). Needs the ``plot``
        extra (matplotlib)."""
        if isinstance(row, bool) or not isinstance(row, int) or not 0 <= row < self.batch_size[0]:
            raise ValueError(f"row must be an int in [0, {self.batch_size[0]}), got {row!r}")
        from uas_sep_env.adapters.render import AirspaceRenderer

        a = self.airspace
        renderer = self.__dict__.get("_renderer")
        if renderer is None:
            renderer = AirspaceRenderer(a.scenarios[row], self.layout.sensing_range_m)
            self.__dict__["_renderer"] = renderer
        position = a.position_m[row].cpu().numpy()
        pairs = a.last_nmac.pairs.cpu().numpy()
        pairs = pairs[pairs[:, 0] == row, 1:]
        nmac_positions = position[pairs].mean(axis=1) if len(pairs) else np.zeros((0, 2))
        return renderer.draw(a.scenarios[row], position, a.heading_rad[row].cpu().numpy(),
                             a.active[row].cpu().numpy(), nmac_positions, float(a.time_s[row]),
                             int(a.safety.nmac_count[row]))

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            seed = int(np.random.default_rng().integers(0, MAX_SEED - self.batch_size[0]))  # OS entropy
        self.airspace.seed(int(seed))
