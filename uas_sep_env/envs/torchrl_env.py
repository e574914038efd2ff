"""Native batched TorchRL environment over :class:`~uas_sep_env.core.BatchedAirspace`."""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from uas_sep_env.core import ScenarioSource, StepResult
from uas_sep_env.keys import ACTION_KEY
from uas_sep_env.reward import RewardFunction
from uas_sep_env.scenario import Scenario
from uas_sep_env.validation import check_action_codes

from ._build import make_airspace

__all__ = ["UASSepTorchEnv"]


class UASSepTorchEnv(EnvBase):
    """``B`` airspaces stepped together as one TorchRL env with batch size ``[B]``.

    Keys (``N`` flight slots, ``F`` features; see :class:`~uas_sep_env.layout.ObservationLayout`):

    * ``("agents", "observation")`` ``(B, N, F)`` float, physical units;
    * ``("agents", "active")`` ``(B, N, 1)`` bool, aircraft flying (only their rows,
      actions and rewards mean anything; use it as the loss mask);
    * ``("agents", "action")`` ``(B, N)`` int64 codes {0, 1, 2} = decelerate, hold, accelerate;
    * ``("next", "agents", "reward")`` ``(B, N, 1)``, zero for aircraft that did not act;
    * ``("next", "agents", "done")`` / ``("next", "agents", "terminated")`` ``(B, N, 1)`` bool:
      the aircraft arrived this step (``terminated``), or that or the episode ended
      (``done``). They are per-aircraft *observations* for value targets (GAE), not env
      done keys, so an arrival never resets the batch row;
    * ``("next", "agents", "nmac")`` ``(B, N, 1)`` bool: an NMAC of this aircraft began;
    * ``("stats", "nmac_count" | "flights_completed")`` ``(B,)`` int64 running counts,
      ``("stats", "time_s")`` ``(B,)`` float;
    * root ``done`` / ``terminated`` / ``truncated`` ``(B, 1)``: every flight arrived /
      time limit.

    Row ``b`` is seeded with ``seed + b`` by :meth:`set_seed`, so it replays a
    :class:`~uas_sep_env.envs.gym_env.UASSepEnv` reset with that seed. Partial resets
    (``"_reset"`` entries, as collectors send) restart only the selected rows.

    Args:
        num_envs: ``B``.
        scenario, sensing_range_m, num_intruders, reward_fn: as for ``UASSep-v0``.
        device: Where state and outputs live (CPU or CUDA).
        validate_actions: Check action dtype, shape and range each step (default True).
        seed: Optional seed applied at construction.
    """

    batch_locked = True

    def __init__(self, num_envs: int = 1, scenario: Scenario | ScenarioSource | str | Path | None = None,
                 sensing_range_m: float = 750.0, num_intruders: int = 8,
                 reward_fn: RewardFunction | None = None, device: torch.device | str = "cpu",
                 validate_actions: bool = True, seed: int | None = None) -> None:
        airspace = make_airspace(scenario, num_envs, sensing_range_m, num_intruders, reward_fn, device)
        super().__init__(device=airspace.device, batch_size=torch.Size([num_envs]))
        self.airspace = airspace
        self.layout = airspace.layout
        self.n_flights = airspace.n_flights
        self.validate_actions = validate_actions
        self._make_specs()
        if seed is not None:
            self.set_seed(seed)

    def _make_specs(self) -> None:
        b, n, f = self.batch_size[0], self.n_flights, self.layout.size
        dev = self.device
        low, high = (torch.as_tensor(x, device=dev) for x in self.layout.bounds())
        flag = Binary(n=1, shape=(b, n, 1), dtype=torch.bool, device=dev)
        self.observation_spec = Composite(
            agents=Composite(
                observation=Bounded(low.expand(b, n, f), high.expand(b, n, f), shape=(b, n, f),
                                    dtype=torch.float32, device=dev),
                active=flag.clone(), done=flag.clone(), terminated=flag.clone(), nmac=flag.clone(),
                shape=(b, n), device=dev,
            ),
            stats=Composite(
                nmac_count=Unbounded(shape=(b,), dtype=torch.int64, device=dev),
                flights_completed=Unbounded(shape=(b,), dtype=torch.int64, device=dev),
                time_s=Unbounded(shape=(b,), dtype=torch.float32, device=dev),
                shape=(b,), device=dev,
            ),
            shape=(b,), device=dev,
        )
        self.action_spec = Composite(
            agents=Composite(action=Categorical(3, shape=(b, n), dtype=torch.int64, device=dev),
                             shape=(b, n), device=dev),
            shape=(b,), device=dev,
        )
        self.reward_spec = Composite(
            agents=Composite(reward=Unbounded(shape=(b, n, 1), device=dev), shape=(b, n), device=dev),
            shape=(b,), device=dev,
        )
        done = Binary(n=1, shape=(b, 1), dtype=torch.bool, device=dev)
        self.done_spec = Composite(done=done.clone(), terminated=done.clone(),
                                   truncated=done.clone(), shape=(b,), device=dev)

    def _output(self, result: StepResult, with_reward: bool) -> TensorDict:
        b, n = self.batch_size[0], self.n_flights
        terminated = result.terminated.unsqueeze(-1)
        truncated = result.truncated.unsqueeze(-1)
        done = terminated | truncated
        arrived = result.arrived.unsqueeze(-1)
        agents = {
            "observation": result.observation,
            "active": result.active.unsqueeze(-1),
            "terminated": arrived | terminated.unsqueeze(-1),
            "done": arrived | done.unsqueeze(-1),
            "nmac": result.nmac.per_aircraft.unsqueeze(-1),
        }
        if with_reward:
            agents["reward"] = result.reward.unsqueeze(-1)
        a = self.airspace
        return TensorDict(
            {
                "agents": TensorDict(agents, batch_size=(b, n), device=self.device),
                "stats": TensorDict({"nmac_count": a.safety.nmac_count.clone(),
                                     "flights_completed": a.finished.sum(-1),
                                     "time_s": a.time_s.clone()}, batch_size=(b,), device=self.device),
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

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self.airspace.seed(int(seed))
