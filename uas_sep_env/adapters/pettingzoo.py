"""``UASSep-v0`` as a PettingZoo ``ParallelEnv``: one agent per flight slot.

``parallel_env(stages=(...))`` runs the Gymnasium env ``UASSep-v0`` (the batched core with
one row) under a stack of :class:`~uas_sep_env.stages.Stage` objects, applied in order as
:class:`~uas_sep_env.wrappers.StageWrapper` (innermost first: threat models, then filters),
and splits its joint observation, action, reward and cost into per-aircraft entries.

Agents are the flight slots ``"uav_0" ... "uav_{N-1}"`` (``possible_agents``). Two modes:

* **live** (default, PettingZoo's agents-come-and-go convention): ``agents`` are exactly the
  aircraft flying. A flight appears in the step it spawns (its first observation, reward 0)
  and leaves after the step it arrives (``terminations[agent] = True``); at the time limit
  the remaining agents are truncated. ``agents == []`` only when the episode is over: a step
  that leaves the airspace empty while flights are still scheduled advances the clock
  (holding, which flies no one) to the next spawn, so one step can last more than 1 s then
  (``infos[agent]["time_s"]`` is the clock). A flight that spawns in the step that ends the
  episode never appears.
* **fixed** (``fixed_agents=True``, PettingZoo's agent-death convention with the whole agent
  set at reset): every slot is an agent from ``reset`` on, one step is always 1 s; a slot not
  flying yet observes a zero row, gets reward 0 and its action is ignored
  (``infos[agent]["active"]`` says which fly). An aircraft's arrival is the termination of
  exactly that agent (``terminations[agent] = True``, its last observation the zero row), and
  the agent then leaves ``agents``: PettingZoo never revives an agent within an episode, and a
  slot flies once per episode, so the slot's next flight is that of the next episode, a fresh
  episode for the agent from ``reset``. At the time limit the remaining agents are truncated.

Neither mode keeps a constant agent set with per-agent episode ends: PettingZoo's parallel API
(``pettingzoo.test.parallel_api_test``) removes a terminated agent and forbids reviving it,
while SuperSuit's ``pettingzoo_env_to_vec_env_v1`` needs ``agents == possible_agents`` at every
step. :func:`uas_sep_env.adapters.supersuit.markov_agents` bridges the two for SuperSuit and SB3: over
the live env, each slot becomes one vector sub-env whose episodes are its flights.

Per agent: observation ``Box(F,)``, the aircraft's row in the layout of
:class:`~uas_sep_env.layout.ObservationLayout` (physical units, bounds of the stage-widened
layout; with ``scale_observations=True`` divided by the package's frozen
:class:`~uas_sep_env.agent_observation.ObservationScale`, the same under every stack);
action ``Discrete(3)`` (0 / 1 / 2 = decelerate / hold / accelerate); reward the aircraft's
reward. ``infos[agent]`` holds the truth the policy must not see: ``cost``,
``active``, ``acted``, ``arrived``, ``nmac`` (an NMAC of this aircraft began this step),
``nmac_partners`` (their slots), ``nearest_separation_m``, ``position_m`` ``(2,)``,
``intruder_ids`` ``(K,)`` (slot in each intruder slot, -1 empty), ``nmac_count`` (episode,
all aircraft), ``time_s``; each action filter's per-aircraft report under its
``report_key`` (e.g. ``infos[agent]["cbf"]["overridden"]``); at the episode's end also
``episode_stats`` (see ``UASSep-v0``) and the filters' ``<report_key>_episode`` rates.
In both modes a step's dicts hold the agents that flew it (and, live, the ones that joined).

Seeds: ``reset(seed=s)`` flies the traffic of ``UASSep-v0`` reset with seed ``s`` and also
seeds every agent's action and observation space (so sampled actions replay).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from uas_sep_env.adapters.registration import ENV_ID, register_envs
from uas_sep_env.constants import NUM_ACTIONS
from uas_sep_env.stages.base import ActionStage, Stage

try:
    from pettingzoo import ParallelEnv
except ImportError as error:  # pragma: no cover - depends on the installation
    raise ImportError("uas_sep_env.adapters.pettingzoo needs PettingZoo: pip install 'uas-sep-env[pettingzoo]' "
                      "(or pip install 'pettingzoo>=1.24')") from error

__all__ = ["UASSepParallelEnv", "parallel_env", "agent_name"]

HOLD = 1


def agent_name(slot: int) -> str:
    """The PettingZoo name of flight slot ``slot``: ``"uav_<slot>"``."""
    return f"uav_{slot}"


def _check_stages(stages: Any) -> tuple[Stage, ...]:
    if isinstance(stages, Stage):
        raise TypeError("stages must be a sequence of uas_sep_env.stages.Stage objects; wrap a single "
                        "stage as stages=(stage,)")
    if isinstance(stages, str | bytes) or not isinstance(stages, Sequence):
        raise TypeError(f"stages must be a sequence of uas_sep_env.stages.Stage objects, got "
                        f"{type(stages).__name__}")
    for i, stage in enumerate(stages):
        if not isinstance(stage, Stage):
            raise TypeError(f"stages[{i}] must be a uas_sep_env.stages.Stage, got {type(stage).__name__}")
    return tuple(stages)


def _code(value: Any, agent: str) -> int:
    """One agent's action code, checked: an integer in {0, 1, 2} (no rounding, no bools)."""
    array = np.asarray(value)
    if array.dtype == np.bool_ or array.dtype.kind not in "iu":
        raise TypeError(f"actions[{agent!r}] must be an integer code in {{0, 1, 2}} (decelerate, hold, "
                        f"accelerate), got {type(value).__name__} {value!r}")
    if array.shape not in ((), (1,)):
        raise ValueError(f"actions[{agent!r}] must be one code, got an array of shape {array.shape}")
    code = int(array.reshape(()))
    if not 0 <= code < NUM_ACTIONS:
        raise ValueError(f"actions[{agent!r}] must be in {{0, 1, 2}} (decelerate, hold, accelerate), got {code}")
    return code


class UASSepParallelEnv(ParallelEnv):  # type: ignore[misc]
    """PettingZoo ``ParallelEnv`` over ``UASSep-v0`` (see the module docstring for the spec).

    Args:
        stages: :class:`~uas_sep_env.stages.Stage` objects applied in order as
            :class:`~uas_sep_env.wrappers.StageWrapper` (the first is innermost); an action
            filter filters the joint action of all agents.
        fixed_agents: ``False`` (live agents, default) or ``True`` (every slot an agent from
            reset until its aircraft arrives).
        scale_observations: Divide each row by the frozen ``ObservationScale()`` (outermost, after the
            stages; :class:`~uas_sep_env.adapters.scaling.ScaleObservation`), for policies that expect
            inputs of order one (SB3's MLPs).
        render_mode: ``None``, ``"rgb_array"`` or ``"human"`` (rendered by the single env).
        **env_kwargs: Keyword arguments of ``UASSep-v0`` (``scenario``, ``sensing_range_m``,
            ``num_intruders``, ``reward_fn``, ``cost_fn``, ``device``).

    Attributes:
        env: The wrapped Gymnasium stack (``UASSep-v0`` under the stage wrappers).
        layout: The observation layout the agents see (widened by the stages).
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10, "name": "uas_sep_v0",
                "is_parallelizable": True}

    def __init__(self, *, stages: Sequence[Stage] = (), fixed_agents: bool = False,
                 scale_observations: bool = False, render_mode: str | None = None, **env_kwargs: Any) -> None:
        super().__init__()
        for name, flag in (("fixed_agents", fixed_agents), ("scale_observations", scale_observations)):
            if not isinstance(flag, bool):
                raise TypeError(f"{name} must be a bool, got {type(flag).__name__} {flag!r}")
        stages = _check_stages(stages)
        register_envs()
        from uas_sep_env.wrappers import StageWrapper

        env: gym.Env = gym.make(ENV_ID, render_mode=render_mode, **env_kwargs)
        for stage in stages:
            env = StageWrapper(env, stage)
        if scale_observations:
            from uas_sep_env.adapters.scaling import ScaleObservation

            env = ScaleObservation(env)
        self.env = env
        self.stages = stages
        self.fixed_agents = fixed_agents
        self.scale_observations = scale_observations
        self.render_mode = render_mode
        self.layout = env.get_wrapper_attr("layout")
        box = env.observation_space["observation"]
        self._n = int(box.shape[0])
        self._report_keys = tuple(s.report_key for s in stages if isinstance(s, ActionStage))
        self.possible_agents: list[str] = [agent_name(i) for i in range(self._n)]
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self.observation_spaces = {a: spaces.Box(box.low[i], box.high[i], dtype=np.float32)
                                   for i, a in enumerate(self.possible_agents)}
        self.action_spaces = {a: spaces.Discrete(NUM_ACTIONS) for a in self.possible_agents}
        self.agents: list[str] = []
        self._over = True  # until the first reset

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> spaces.Box:
        """``Box(F,)`` float32 of ``agent`` (the same object every call)."""
        return self.observation_spaces[self._known(agent)]

    def action_space(self, agent: str) -> spaces.Discrete:
        """``Discrete(3)`` of ``agent`` (the same object every call)."""
        return self.action_spaces[self._known(agent)]

    def _known(self, agent: Any) -> str:
        if agent not in self._index:
            raise ValueError(f"unknown agent {agent!r}; agents are 'uav_0' ... 'uav_{self._n - 1}'")
        return agent

    # ------------------------------------------------------------------ helpers
    def _seed_spaces(self, seed: int) -> None:
        children = np.random.SeedSequence(seed).spawn(self._n)
        for agent, child in zip(self.possible_agents, children, strict=True):
            state = child.generate_state(2)
            self.action_spaces[agent].seed(int(state[0]))
            self.observation_spaces[agent].seed(int(state[1]))

    def _joint_action(self, actions: Any) -> np.ndarray:
        if not isinstance(actions, Mapping):
            raise TypeError(f"actions must be a dict {{agent: code}}, got {type(actions).__name__}")
        live = set(self.agents)
        for agent in actions:
            if agent not in self._index:
                raise ValueError(f"actions holds an unknown agent {agent!r}; agents are 'uav_0' ... "
                                 f"'uav_{self._n - 1}'")
            if agent not in live:
                raise ValueError(f"actions holds {agent!r}, which is not in env.agents (not flying: not yet "
                                 "spawned or already arrived)")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"actions must hold a code for every agent in env.agents; missing {missing}")
        codes = np.full(self._n, HOLD, dtype=np.int64)  # slots without an agent do not fly
        for agent, value in actions.items():
            codes[self._index[agent]] = _code(value, agent)
        return codes

    def _agent_info(self, info: dict[str, Any], i: int, nmac_partners: list[list[int]]) -> dict[str, Any]:
        out: dict[str, Any] = {
            "cost": float(info["agent_costs"][i]),
            "active": bool(info["active"][i]),
            "acted": bool(info["acted"][i]),
            "arrived": bool(info["arrived"][i]),
            "nmac": bool(nmac_partners[i]),
            "nmac_partners": np.asarray(nmac_partners[i], dtype=np.int64),
            "nearest_separation_m": float(info["nearest_separation_m"][i]),
            "position_m": info["positions_m"][i],
            "intruder_ids": info["intruder_ids"][i],
            "nmac_count": int(info["nmac_count"]),
            "time_s": float(info["time_s"]),
        }
        for key in self._report_keys:
            if key in info:
                out[key] = {k: v[i].item() if v[i].ndim == 0 else v[i] for k, v in info[key].items()
                            if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == self._n}
        if "remote_id" in info:
            out["remote_id"] = {k: v[i].item() for k, v in info["remote_id"].items()}
        return out

    def _infos(self, info: dict[str, Any], agents: list[str], end: bool) -> dict[str, dict[str, Any]]:
        partners: list[list[int]] = [[] for _ in range(self._n)]
        for a, b in np.asarray(info["nmac_pairs"]).reshape(-1, 2).tolist():
            partners[a].append(b)
            partners[b].append(a)
        out = {a: self._agent_info(info, self._index[a], partners) for a in agents}
        if end:
            extras = {k: v for k, v in info.items() if k == "episode_stats" or k.endswith("_episode")}
            for agent_info in out.values():
                agent_info.update(extras)
        return out

    def _active_agents(self, active: np.ndarray) -> list[str]:
        return [self.possible_agents[i] for i in np.flatnonzero(active)]

    # ------------------------------------------------------------------ PettingZoo API
    def reset(self, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Start an episode; ``seed`` (an int in ``[0, 2**32)``) as for ``UASSep-v0``."""
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self._seed_spaces(int(seed))
        self._over = False
        if not self.fixed_agents:
            while not obs["active"].any():  # no flight yet: advance to the first spawn
                obs, _, terminated, truncated, info = self.env.step(np.full(self._n, HOLD, dtype=np.int64))
                if terminated or truncated:
                    raise ValueError("the scenario's episode ended before any flight spawned")
        self.agents = list(self.possible_agents) if self.fixed_agents else self._active_agents(obs["active"])
        rows = obs["observation"]
        return {a: rows[self._index[a]] for a in self.agents}, self._infos(info, self.agents, end=False)

    def step(self, actions: dict[str, Any]) -> tuple[dict[str, np.ndarray], dict[str, float], dict[str, bool],
                                                     dict[str, bool], dict[str, dict[str, Any]]]:
        """One joint step (1 s; in live mode longer across an empty airspace, see the module
        docstring). ``actions`` must hold one code for every agent in ``agents`` and nothing else.

        Raises:
            gymnasium.error.ResetNeeded: the episode is over (or never started).
            TypeError / ValueError: malformed actions (unknown or absent agents, bad codes).
        """
        if self._over:
            raise gym.error.ResetNeeded("the episode has ended (or never started): call reset() before step()")
        codes = self._joint_action(actions)
        obs, _, terminated, truncated, info = self.env.step(codes)
        if self.fixed_agents:
            return self._fixed_step(obs, terminated, truncated, info)
        return self._live_step(obs, terminated, truncated, info)

    def _fixed_step(self, obs: dict[str, Any], terminated: bool, truncated: bool, info: dict[str, Any]) -> Any:
        # The agents before this step: every slot whose aircraft has not arrived yet.
        agents = self.agents
        rows, rewards, arrived = obs["observation"], info["agent_rewards"], info["arrived"]
        observations = {a: rows[self._index[a]] for a in agents}
        reward = {a: float(rewards[self._index[a]]) for a in agents}
        # An arrival ends exactly that agent (``terminated``: every flight has arrived).
        terminations = {a: bool(arrived[self._index[a]]) or bool(terminated) for a in agents}
        truncations = {a: bool(truncated) and not terminations[a] for a in agents}
        end = terminated or truncated
        infos = self._infos(info, agents, end)
        self.agents = [a for a in agents if not (terminations[a] or truncations[a])]
        if end:
            self._over = True
        return observations, reward, terminations, truncations, infos

    def _live_step(self, obs: dict[str, Any], terminated: bool, truncated: bool, info: dict[str, Any]) -> Any:
        acted = info["acted"]  # the agents before this step: exactly the aircraft that flew it
        arrived = info["arrived"]
        rewards = info["agent_rewards"]
        before = self._active_agents(acted)
        # Per acting agent: its outcome of this step.
        rows = obs["observation"]
        observations = {a: rows[self._index[a]] for a in before}
        reward = {a: float(rewards[self._index[a]]) for a in before}
        terminations = {a: bool(arrived[self._index[a]]) for a in before}
        truncations = {a: bool(truncated) and not terminations[a] for a in before}
        infos = self._infos(info, before, end=False)
        end = terminated or truncated
        while not end and not obs["active"].any():  # empty airspace, flights still to come
            obs, _, terminated, truncated, info = self.env.step(np.full(self._n, HOLD, dtype=np.int64))
            end = terminated or truncated
        if end:
            for agent_info in infos.values():
                agent_info.update({k: v for k, v in info.items()
                                   if k == "episode_stats" or k.endswith("_episode")})
            self._over = True
            self.agents = []
            return observations, reward, terminations, truncations, infos
        # Flights that spawned this step (or across an empty airspace) join with their first observation.
        new = [self.possible_agents[i] for i in np.flatnonzero(obs["active"] & ~acted)]
        if new:
            rows, rewards = obs["observation"], info["agent_rewards"]
            for a in new:
                observations[a] = rows[self._index[a]]
                reward[a] = float(rewards[self._index[a]])
                terminations[a] = False
                truncations[a] = False
            infos.update(self._infos(info, new, end=False))
        self.agents = self._active_agents(obs["active"])
        return observations, reward, terminations, truncations, infos

    def render(self) -> np.ndarray | None:
        """The single env's frame (``render_mode="rgb_array"``) or window (``"human"``)."""
        return self.env.render()

    def close(self) -> None:
        self.env.close()


def parallel_env(*, stages: Sequence[Stage] = (), fixed_agents: bool = False, scale_observations: bool = False,
                 render_mode: str | None = None, **env_kwargs: Any) -> UASSepParallelEnv:
    """A PettingZoo ``ParallelEnv`` over ``UASSep-v0`` (module docstring; same arguments as
    :class:`UASSepParallelEnv`).

    Example:
        >>> from uas_sep_env.adapters.pettingzoo import parallel_env
        >>> from uas_sep_env.stages import make_filter, make_threat
        >>> env = parallel_env(stages=(make_threat("adversarial", 0.5), make_filter("action", 0.7)))
        >>> observations, infos = env.reset(seed=0)
        >>> observations, rewards, terminations, truncations, infos = env.step(
        ...     {agent: 1 for agent in env.agents})
        >>> env.observation_space("uav_0").shape, sorted(infos[env.agents[0]]["cbf"])
        ((44,), ['filtered_action', 'infeasible', 'min_barrier', 'nominal_action', 'overridden'])
    """
    return UASSepParallelEnv(stages=stages, fixed_agents=fixed_agents, scale_observations=scale_observations,
                             render_mode=render_mode, **env_kwargs)
