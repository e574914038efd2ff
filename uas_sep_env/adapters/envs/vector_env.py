"""``gymnasium.make_vec("UASSep-v0", num_envs=N, vectorization_mode="vector_entry_point")``:
a Gymnasium ``VectorEnv`` on the batched core (no per-env Python loop in a step)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from uas_sep_env.cost import CostFunction
from uas_sep_env.reward import RewardFunction
from uas_sep_env.rng import MAX_SEED
from uas_sep_env.scenario import Scenario
from uas_sep_env.simulator.core import ScenarioSource, StepResult, check_seed
from uas_sep_env.stages.base import Stage
from uas_sep_env.stages.plan import StagePlan, hand_to
from uas_sep_env.validation import check_action_codes, check_int

from ._build import make_airspace
from ._keywords import reject_unknown_keywords
from ._reports import ReportTally
from .gym_env import observation_space_for

__all__ = ["UASSepVectorEnv"]


def _reset_info(result: StepResult) -> dict[str, np.ndarray]:
    """The per-aircraft info of a reset: who flies, no one acted or arrived, intruder ids."""
    active = result.active.cpu().numpy().copy()
    return {"active": active, "acted": np.zeros_like(active), "arrived": np.zeros_like(active),
            "intruder_ids": result.intruder_ids.cpu().numpy()}


def _scattered(values: np.ndarray, index: np.ndarray, size: int) -> np.ndarray:
    """``(size,)`` zeros with ``values`` at ``index``."""
    out = np.zeros(size, dtype=values.dtype)
    out[index] = values
    return out


class UASSepVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` copies of ``UASSep-v0`` stepped as one batch.

    Autoreset (``autoreset_mode``): ``NEXT_STEP`` (Gymnasium's default) -- the step after an
    episode ends resets that sub-env and ignores its action (:attr:`autoreset_pending` says
    which sub-envs the next step resets); ``DISABLED`` -- nothing restarts by itself: restart
    sub-envs with ``reset(options={"reset_mask": mask})`` (what Stable-Baselines3's and
    other libraries' same-step resets are built on; a finished sub-env stepped again flies
    no one and its action is ignored). ``reset(seed=s)`` seeds sub-env ``b`` with ``s + b``,
    so it replays ``UASSep-v0`` reset with that seed; a partial reset takes ``seed`` as a
    list with one entry per sub-env (``None`` entries: continue that sub-env's stream).
    ``info`` holds ``agent_rewards`` and ``agent_costs`` ``(num_envs, N)``, ``cost``
    ``(num_envs,)`` (team sums), ``active``, ``acted`` (flew this step's action) and
    ``arrived`` (reached its destination this step) ``(num_envs, N)`` bool, ``intruder_ids``
    ``(num_envs, N, K)``, ``nmac_count`` and, for sub-envs whose episode just ended,
    ``episode_stats`` (masked per Gymnasium's vector-info convention); row ``b`` of each
    per-aircraft entry is what ``UASSep-v0`` seeded ``seed + b`` reports. In a step that
    resets a sub-env (or steps a finished one) its ``acted`` and ``arrived`` are all false, as
    its rewards are zero: no aircraft flew. ``reset`` reports ``active``, ``acted``,
    ``arrived`` (all false) and ``intruder_ids``. Wrap it with the stages of
    :mod:`uas_sep_env.wrappers.vector`, or give the stages to the simulator with
    ``stages=[...]`` (innermost first, as for ``UASSep-v0``; a sub-env about to autoreset
    is no decision of its action filters): the same results, bit for bit.

    ``max_episode_steps`` (what ``gym.make_vec(..., max_episode_steps=N)`` passes here, as
    Gymnasium's ``TimeLimit`` does for the single env): each sub-env's episode is truncated
    after ``N`` steps (``truncated`` true, ``episode_stats`` of that step), else it ends when
    the scenario's time limit does. Unknown keywords raise a ``TypeError`` that names the
    wrapper holding the setting (``R=`` -> ``GNSSDegradation``, ``R_max=`` -> the filters).
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, scenario: Scenario | ScenarioSource | str | Path | None = None,
                 sensing_range_m: float = 750.0, num_intruders: int = 8,
                 reward_fn: RewardFunction | None = None, device: torch.device | str = "cpu",
                 render_mode: str | None = None, cost_fn: CostFunction | None = None,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 kernel: str = "auto", max_episode_steps: int | None = None,
                 stages: StagePlan | Sequence[Stage] | None = None, **unknown: Any) -> None:
        reject_unknown_keywords(type(self), unknown, "vector")  # R=..., R_max=...: name the wrapper
        if render_mode is not None:
            raise ValueError("the vector env does not render; render a single UASSep-v0 instead")
        mode = AutoresetMode(autoreset_mode) if isinstance(autoreset_mode, str) else autoreset_mode
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.DISABLED):
            raise ValueError(f"autoreset_mode must be NEXT_STEP or DISABLED, got {autoreset_mode!r}")
        self.metadata = {**self.metadata, "autoreset_mode": mode}
        self.autoreset_mode = mode
        self.max_episode_steps = None if max_episode_steps is None else check_int(
            max_episode_steps, "max_episode_steps", 1)
        self._steps = np.zeros(num_envs, dtype=np.int64)  # steps of each sub-env's episode
        self.airspace = make_airspace(scenario, num_envs, sensing_range_m, num_intruders, reward_fn, device,
                                      cost_fn=cost_fn, kernel=kernel, stages=stages)
        self.num_envs = num_envs
        self.n_flights = self.airspace.n_flights
        plan = self.airspace.stages
        self._tally = None if plan is None else ReportTally(plan, num_envs)
        self.layout = self.airspace.layout if plan is None else plan.layout
        self.single_observation_space = observation_space_for(self.airspace, self.layout)
        self.single_action_space = gym.spaces.MultiDiscrete(np.full(self.n_flights, 3, dtype=np.int64))
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.render_mode = None
        self._autoreset = np.zeros(num_envs, dtype=bool)
        self._ended = np.zeros(num_envs, dtype=bool)
        self._seeded = False

    def hand_stages(self, stages: Sequence[Stage]) -> StagePlan:
        """Run ``stages`` (the stage objects of the vector wrappers directly on this env,
        innermost first) after the ones this env was built with
        (:meth:`uas_sep_env.simulator.core.BatchedAirspace.hand_stages`): the observation spaces and
        :attr:`layout` become the stack's; the next call must be :meth:`reset`."""
        plan, changed = hand_to(self.airspace, stages)
        if changed:
            self._tally = ReportTally(plan, self.num_envs)
            self.layout = plan.layout
            self.single_observation_space = observation_space_for(self.airspace, self.layout)
            self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        return plan

    def _obs(self, result: StepResult) -> dict[str, np.ndarray]:
        return {"observation": result.observation.cpu().numpy().copy(),
                "active": result.active.cpu().numpy().astype(np.int8)}

    @property
    def autoreset_pending(self) -> np.ndarray:
        """``(num_envs,)`` bool: sub-envs whose next step is a reset (their action ignored)."""
        return self._autoreset.copy()

    def reset(self, *, seed: int | list[int | None] | None = None,  # type: ignore[override]
              options: dict[str, Any] | None = None):
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if mask is not None:
            return self._partial_reset(mask, seed)
        if isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            check_seed(int(seed) + self.num_envs - 1, f"seed + num_envs - 1 (seed={seed})")
            check_seed(seed)
        super().reset(seed=seed if not isinstance(seed, list) else None)
        if seed is not None:
            self.airspace.seed(seed)
        elif not self._seeded:
            self.airspace.seed(int(self.np_random.integers(0, MAX_SEED - self.num_envs)))
        self._seeded = True
        result = self.airspace.reset()
        self._autoreset[:] = False
        self._ended[:] = False
        self._steps[:] = 0
        info = _reset_info(result)
        if self._tally is not None:
            self._tally.restart()
            info.update(self._tally.info(result, np.zeros(self.num_envs, dtype=bool)))
        return self._obs(result), info

    def _partial_reset(self, mask: Any, seed: Any) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        mask = np.asarray(mask)
        if mask.dtype != np.bool_ or mask.shape != (self.num_envs,):
            raise ValueError(f"options['reset_mask'] must be a bool array of shape ({self.num_envs},), "
                             f"got {mask.dtype} {mask.shape}")
        if not mask.any():
            raise ValueError("options['reset_mask'] must select at least one sub-env")
        if seed is not None and (not isinstance(seed, list | tuple) or len(seed) != self.num_envs):
            raise ValueError(f"with a reset_mask, seed must be None or a list of {self.num_envs} "
                             "seeds (None entries allowed)")
        if not self._seeded:  # draw the unseeded rows' seeds first: the given ones then win
            self.airspace.seed(int(self.np_random.integers(0, MAX_SEED - self.num_envs)))
            self._seeded = True
        for b, s in enumerate(seed or ()):
            if s is not None and mask[b]:
                self.airspace.seed_row(b, s)
        result = self.airspace.reset(torch.as_tensor(mask))
        self._autoreset[mask] = False
        self._ended[mask] = False
        self._steps[mask] = 0
        info = {**_reset_info(result), "_reset": mask.copy()}
        if self._tally is not None:
            self._tally.restart(mask)
            info.update(self._tally.info(result, np.zeros(self.num_envs, dtype=bool)))
        return self._obs(result), info

    def step(self, actions):  # type: ignore[no-untyped-def]
        codes = check_action_codes(actions, (self.num_envs, self.n_flights), name="actions")
        tensor = torch.as_tensor(np.asarray(codes, dtype=np.int64), device=self.airspace.device)
        resetting = self._autoreset
        result = self.airspace.step(tensor, restart=torch.as_tensor(resetting))
        reward = result.reward.sum(-1).cpu().numpy().astype(np.float64)
        agent_rewards = result.reward.cpu().numpy()
        agent_costs = result.cost.cpu().numpy()
        acted = result.acted.cpu().numpy().copy()  # read before a reset replaces `result`
        arrived = result.arrived.cpu().numpy().copy()
        over = self._ended  # DISABLED mode: sub-envs stepped after their end
        terminated = result.terminated.cpu().numpy() & ~resetting & ~over
        truncated = result.truncated.cpu().numpy() & ~resetting & ~over
        counted = ~resetting & ~over
        self._steps[~counted] = 0
        self._steps[counted] += 1
        if self.max_episode_steps is not None:  # as Gymnasium's TimeLimit: truncated at the limit
            truncated |= counted & (self._steps >= self.max_episode_steps)
        info: dict[str, Any] = {}
        ended = terminated | truncated
        if ended.any():
            # The ended sub-envs only (masked entries are zeros, Gymnasium's convention).
            index = np.flatnonzero(ended)
            stats = self.airspace.episode_stats(torch.as_tensor(index, device=self.airspace.device))
            info["episode_stats"] = {k: _scattered(v.cpu().numpy(), index, self.num_envs)
                                     for k, v in stats.items()}
            info["_episode_stats"] = ended.copy()
        quiet = resetting | over
        reward[quiet] = 0.0
        agent_rewards[quiet] = 0.0
        agent_costs[quiet] = 0.0
        acted[quiet] = False
        arrived[quiet] = False
        info["agent_rewards"] = agent_rewards
        info["agent_costs"] = agent_costs
        info["cost"] = agent_costs.sum(-1).astype(np.float64)
        info["active"] = result.active.cpu().numpy().copy()
        info["acted"] = acted
        info["arrived"] = arrived
        info["intruder_ids"] = result.intruder_ids.cpu().numpy()
        info["nmac_count"] = self.airspace.safety.nmac_count.cpu().numpy()
        if self._tally is not None:
            info.update(self._tally.info(result, ended, restarting=resetting))
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            self._autoreset = ended
        else:
            self._ended = self._ended | ended
        return self._obs(result), reward, terminated, truncated, info
