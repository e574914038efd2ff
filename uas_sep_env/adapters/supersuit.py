"""SuperSuit and Stable-Baselines3 on the PettingZoo env: one vector sub-env per flight slot,
whose episodes are that slot's flights.

SuperSuit's ``pettingzoo_env_to_vec_env_v1`` turns a PettingZoo ``ParallelEnv`` into a vector
env with one sub-env per possible agent (``MarkovVectorEnv``): it passes each agent's
``terminations`` / ``truncations`` through as that sub-env's, needs an observation of every
possible agent in every step and ``agents == possible_agents`` after it, and resets the
whole env once every agent is done. PettingZoo's parallel API removes a terminated agent and
never revives it (``parallel_api_test``), and SuperSuit's ``black_death_v3`` (3.11), the usual
bridge, fixes the agent set at ``reset`` and replaces every agent's done by the episode's
(an arrival would not end anything). Two pieces here close that gap:

* :func:`markov_agents` -- a ``ParallelEnv`` wrapper (black death that keeps per-agent ends):
  every possible agent is present at every step; an agent absent from the wrapped env
  observes zeros and gets reward 0 (*padding*). Its episodes: each stretch of the wrapped
  env's life of the agent ends with that agent's termination / truncation; each padding
  stretch ends (``terminations[agent] = True``, reward 0) in the step the agent (re)joins, so
  its first observation starts a fresh episode, or with the wrapped episode. Over the live
  :func:`uas_sep_env.adapters.pettingzoo.parallel_env` an agent's episodes are therefore exactly its
  slot's flights: spawn to arrival (termination) or to the time limit (truncation). Padding
  episodes have return 0 and end by termination, so a critic learns the value 0 for a zero
  row instead of the return of the aircraft that will spawn in that slot; they still take
  their share of each batch (SB3 cannot drop steps). At the end of each flight-episode
  ``infos[agent]["episode"]`` holds what SB3's ``Monitor`` writes (``r`` return, ``l`` steps,
  ``t`` seconds since construction), so SB3's logger reports flights, not padding.
* :class:`SeededSB3VecEnv` -- SuperSuit's SB3 adapter (``concat_vec_envs_v1(...,
  base_class="stable_baselines3")``) with SB3's seeding: ``seed(s)`` (``PPO(seed=s)`` calls
  it; SuperSuit's own adapter raises ``'ConcatVecEnv' object has no attribute 'seed'``)
  passes ``s`` to the next ``reset``, so concatenated copy ``c`` replays the parallel env
  reset with seed ``s + c`` (SuperSuit's ``ConcatVecEnv`` convention, ``num_cpus <= 1``; its
  multi-process ``ProcConcatVec`` gives process ``p`` the seed ``s + p``, to which that
  process's copies add their own index); it also sets
  ``infos[i]["TimeLimit.truncated"]`` where a sub-env was truncated, so SB3's PPO bootstraps
  from ``infos[i]["terminal_observation"]`` there (SuperSuit's adapter merges both into
  ``dones`` without it).

Example (the recipe of ``examples/supersuit_ppo.py``)::

    import supersuit as ss
    from stable_baselines3 import PPO
    from uas_sep_env.adapters.pettingzoo import parallel_env
    from uas_sep_env.adapters.supersuit import SeededSB3VecEnv, markov_agents

    env = markov_agents(parallel_env(scale_observations=True))     # 65 slots, always present
    venv = ss.pettingzoo_env_to_vec_env_v1(env)                     # one sub-env per slot
    venv = SeededSB3VecEnv(ss.concat_vec_envs_v1(venv, 4, base_class="gymnasium"))
    model = PPO("MlpPolicy", venv, seed=0)                          # parameter sharing
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from gymnasium import spaces

try:
    from pettingzoo import ParallelEnv
    from pettingzoo.utils.wrappers import BaseParallelWrapper
    from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper
except ImportError as error:  # pragma: no cover - depends on the installation
    raise ImportError("uas_sep_env.adapters.supersuit needs PettingZoo, SuperSuit and Stable-Baselines3: "
                      "pip install 'uas-sep-env[supersuit]'") from error

__all__ = ["MarkovAgents", "markov_agents", "SeededSB3VecEnv"]


class MarkovAgents(BaseParallelWrapper):  # type: ignore[misc]
    """Every possible agent always present; per-agent episodes with padding between them
    (module docstring). Wraps any ``ParallelEnv`` whose agents share one ``Box`` observation
    space; ``agents`` is ``possible_agents`` while the wrapped episode runs, ``[]`` after.

    Args:
        env: The PettingZoo ``ParallelEnv`` (for flights as episodes: the live
            :func:`uas_sep_env.adapters.pettingzoo.parallel_env`).

    Raises:
        TypeError: ``env`` is not a ``ParallelEnv``, or an agent's observation space is not a
            ``Box`` equal to the others'.
    """

    def __init__(self, env: ParallelEnv) -> None:
        if not isinstance(env, ParallelEnv):
            raise TypeError(f"env must be a pettingzoo.ParallelEnv, got {type(env).__name__}")
        super().__init__(env)
        self.possible_agents = list(env.possible_agents)
        first = env.observation_space(self.possible_agents[0])
        for agent in self.possible_agents:
            space = env.observation_space(agent)
            if not isinstance(space, spaces.Box) or space != first:
                raise TypeError(f"every agent's observation space must be the same Box (padding is its zeros); "
                                f"{agent!r} has {space}")
        self._zeros = np.zeros(first.shape, dtype=first.dtype)
        self._started = time.perf_counter()
        self._return: dict[str, float] = {}
        self._length: dict[str, int] = {}
        self.agents: list[str] = []

    def _pad(self, observations: dict[str, Any]) -> dict[str, Any]:
        return {a: observations[a] if a in observations else self._zeros.copy() for a in self.possible_agents}

    def reset(self, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
        """The wrapped env's reset, every possible agent present (absent ones padded)."""
        observations, infos = self.env.reset(seed=seed, options=options)
        self.agents = list(self.possible_agents)
        self._return = dict.fromkeys(self.env.agents, 0.0)
        self._length = dict.fromkeys(self.env.agents, 0)
        return self._pad(observations), {a: infos.get(a, {}) for a in self.possible_agents}

    def step(self, actions: dict[str, Any]) -> tuple[dict[str, Any], dict[str, float], dict[str, bool],
                                                     dict[str, bool], dict[str, dict[str, Any]]]:
        """One step of the wrapped env with the actions of its current agents (padding agents'
        actions are dropped); dicts over every possible agent."""
        before = set(self.env.agents)
        observations, rewards, terms, truncs, infos = self.env.step({a: actions[a] for a in self.env.agents})
        end = not self.env.agents
        reward: dict[str, float] = {}
        terminations: dict[str, bool] = {}
        truncations: dict[str, bool] = {}
        out_infos: dict[str, dict[str, Any]] = {}
        for agent in self.possible_agents:
            info = dict(infos.get(agent, {}))
            if agent in before:  # its episode goes on, or ends as the wrapped env says
                reward[agent] = float(rewards[agent])
                terminations[agent], truncations[agent] = bool(terms[agent]), bool(truncs[agent])
                self._return[agent] += reward[agent]
                self._length[agent] += 1
                if terminations[agent] or truncations[agent]:
                    info["episode"] = {"r": self._return.pop(agent), "l": self._length.pop(agent),
                                       "t": round(time.perf_counter() - self._started, 6)}
            else:  # padding: ends when the agent joins (its first observation) or with the episode
                joined = agent in observations
                reward[agent] = 0.0
                terminations[agent], truncations[agent] = joined or end, False
                if joined:
                    self._return[agent], self._length[agent] = 0.0, 0
            out_infos[agent] = info
        if end:
            self.agents = []
        return self._pad(observations), reward, terminations, truncations, out_infos


def markov_agents(env: ParallelEnv) -> MarkovAgents:
    """``env`` with every possible agent always present and per-agent episodes
    (:class:`MarkovAgents`), for ``supersuit.pettingzoo_env_to_vec_env_v1``.

    Example:
        >>> import supersuit as ss
        >>> from uas_sep_env.adapters.pettingzoo import parallel_env
        >>> from uas_sep_env.adapters.supersuit import markov_agents
        >>> venv = ss.pettingzoo_env_to_vec_env_v1(markov_agents(parallel_env()))
        >>> observations, infos = venv.reset(seed=0)
        >>> venv.num_envs, observations.shape
        (65, (65, 44))
    """
    return MarkovAgents(env)


class SeededSB3VecEnv(SB3VecEnvWrapper):  # type: ignore[misc]
    """SuperSuit's SB3 adapter of a gymnasium-base vector env (``concat_vec_envs_v1(...,
    base_class="gymnasium")``) with SB3's seeding and ``TimeLimit.truncated`` (module
    docstring).

    Args:
        venv: SuperSuit's ``ConcatVecEnv`` (or any Gymnasium-style vector env whose ``reset``
            takes ``seed`` and whose infos are a list of dicts).
    """

    def __init__(self, venv: Any) -> None:
        super().__init__(venv)
        self._seed: int | None = None

    def seed(self, seed: int | None = None) -> list[int | None]:
        """Use ``seed`` at the next :meth:`reset` (once, as SB3's vector envs do); returns the
        seed each sub-env's copy is reset with (``seed + copy``, ``None`` for fresh entropy)."""
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0):
            raise ValueError(f"seed must be None or an int >= 0, got {seed!r}")
        self._seed = None if seed is None else int(seed)
        copies = getattr(self.venv, "vec_envs", None)  # ConcatVecEnv's copies (one process)
        per_copy = copies[0].num_envs if copies else self.num_envs
        return [None if seed is None else int(seed) + i // per_copy for i in range(self.num_envs)]

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        if seed is not None:
            self.seed(seed)
        seed, self._seed = self._seed, None
        observations, self.reset_infos = self.venv.reset(seed=seed, options=options)
        return observations

    def step_wait(self) -> tuple[Any, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        observations, rewards, terminations, truncations, infos = self.venv.step_wait()
        terminations, truncations = np.asarray(terminations, bool), np.asarray(truncations, bool)
        for i in np.flatnonzero(truncations & ~terminations):
            infos[i]["TimeLimit.truncated"] = True
        return observations, rewards, terminations | truncations, infos
