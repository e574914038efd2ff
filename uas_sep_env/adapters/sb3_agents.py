"""Per-aircraft, parameter-shared Stable-Baselines3 training: every flight slot of every row of
the batched simulator is one SB3 sub-env.

SB3's standard multi-agent recipe is parameter sharing, one SB3 env per agent (what
SuperSuit's ``pettingzoo_env_to_vec_env_v1`` + ``concat_vec_envs_v1`` build). Here it is built
on the batched core directly: :func:`make_agent_vec_env` steps ``num_rows`` airspace episodes
as one Gymnasium vector env (under any stack of stages) and presents its ``num_rows x N``
flight slots as an SB3 ``VecEnv``, with no per-env Python loop in a step but the per-env
``infos`` list SB3 requires. Stock ``PPO("MlpPolicy", env)`` trains one policy for all
aircraft.

Sub-env ``i`` is slot ``i % N`` of row ``i // N``:

* **observation** ``Box(F,)`` float32 (``F = 44`` by default): the slot's row, put in ``frame``
  and divided by a *frozen* :class:`~uas_sep_env.agent_observation.ObservationScale` (fixed
  constants in the layout's units, so the numbers mean the same under every stack and
  scenario); the box's bounds are the stack-widened layout's bounds so scaled;
* **action** ``Discrete(3)``: 0 / 1 / 2 = decelerate / hold / accelerate;
* **reward** the aircraft's own reward; ``infos[i]["cost"]`` its own safety cost,
  ``infos[i]["acted"]`` whether it flew this step, ``infos[i]["arrived"]``;
* **episode = one flight.** An aircraft's arrival terminates its sub-env's episode
  (``done``, ``TimeLimit.truncated = False``); the row's time limit truncates the flights
  still airborne (``done``, ``TimeLimit.truncated = True``, ``terminal_observation`` the final
  row, so PPO bootstraps from it). A row whose episode ended restarts in the same step (SB3's
  same-step autoreset) and its slots return the new episode's first rows.
* **empty slots** (not yet spawned, or arrived): the observation is the zero row, the reward
  and cost 0, and *every such step is its own one-step episode* (``done = True``,
  ``TimeLimit.truncated = False``). So no flight's return bootstraps into, or through, an
  empty stretch (an aircraft spawning into a slot starts a fresh episode), and the value of
  the zero row is learnt to be exactly 0 (its return). A flying aircraft's row is never the
  zero row (its speed is > 0), so the two never alias. What remains is cost, not bias: empty
  steps take room in the rollout (about two thirds of the slots are empty on average in the
  default scenario with staggered rows) and, after PPO's advantage normalisation, push the
  zero row's action probabilities by a small constant.
* **episode infos**: at the end of a *flight* ``infos[i]["episode"]`` is what SB3's
  ``Monitor`` writes (``r``, ``l`` in steps, ``t``) plus ``cost``, so SB3's ``ep_rew_mean`` is
  the mean flight return; empty one-step episodes write none. Do not wrap the env in
  ``VecMonitor``: it would count every empty step as an episode of return 0. At a row's end
  every slot of that row also gets ``infos[i]["episode_stats"]`` (the row's episode, as
  ``UASSep-v0`` reports it: ``nmac_count``, delays, ...).
* **staggered rows** (``stagger=True``): at every :meth:`AgentVecEnv.reset` row ``b`` is
  flown ``b * P // num_rows`` one-second steps with the hold code before the first
  observation, ``P`` the length of an episode flown at cruise (the spawn window plus the
  longest route at 20 m/s, at most the time limit). Rows then sit at different phases of the
  traffic (ramp-up, peak, drain) and every rollout sees all of them. The pre-roll costs ``P``
  batched steps per ``reset()`` (PPO resets once).
* **seeds** (SB3's conventions; ``PPO(seed=s)`` calls :meth:`AgentVecEnv.seed`): ``seed(s)``
  makes the next ``reset()`` seed row ``b`` with ``s + b`` (``UASSep-v0``'s vector convention)
  and returns that row seed for each of its slots; without ``stagger`` the slots of row ``b``
  then replay ``UASSep-v0`` reset with ``s + b``; with it, the same pre-roll follows from the
  same seed. Same seed, same trajectories.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode

from uas_sep_env.adapters.registration import ENV_ID, register_envs
from uas_sep_env.adapters.vector_layers import nearest_layer, uniform_options
from uas_sep_env.agent_observation import ObservationScale, agent_bounds, agent_rows, check_frame
from uas_sep_env.constants import CRUISE_SPEED_MPS, NUM_ACTIONS
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.simulator.core import check_seed

try:
    from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn
except ImportError as error:  # pragma: no cover - depends on the installation
    raise ImportError("uas_sep_env.adapters.sb3_agents needs Stable-Baselines3: "
                      "pip install 'uas-sep-env[sb3]'") from error

from uas_sep_env.adapters.sb3_batched import BatchedVecEnv  # noqa: E402

__all__ = ["AgentVecEnv", "make_agent_vec_env"]

HOLD = 1
DESCRIPTION_FORMAT = "uas_sep_env.sb3/per_aircraft/1"


class AgentVecEnv(BatchedVecEnv):
    """The flight slots of a ``UASSep-v0`` vector stack as SB3 sub-envs (module docstring).

    Args:
        vector_env: ``gym.make_vec("UASSep-v0", ..., vectorization_mode="vector_entry_point",
            autoreset_mode=AutoresetMode.DISABLED)`` or a vector stage wrapper of it.
        frame: ``"world"`` or ``"ownship"`` (:func:`~uas_sep_env.agent_observation.to_frame`).
        scale: The frozen observation scale (default :class:`ObservationScale()`).
        stagger: Stagger the rows' phases at every reset (module docstring).

    Raises:
        TypeError: not a ``UASSep-v0`` vector stack, or ``scale`` not an ``ObservationScale``.
        ValueError: a vector env that resets by itself, or an unknown ``frame``.
    """

    def __init__(self, vector_env: gym.vector.VectorEnv, frame: str = "world",
                 scale: ObservationScale | None = None, stagger: bool = True) -> None:
        if not isinstance(vector_env, gym.vector.VectorEnv) or not hasattr(vector_env.unwrapped, "airspace"):
            raise TypeError("vector_env must be gym.make_vec('UASSep-v0', ..., vectorization_mode="
                            f"'vector_entry_point') or a vector wrapper of it, got {type(vector_env).__name__}")
        mode = getattr(vector_env.unwrapped, "autoreset_mode", None)
        if mode != AutoresetMode.DISABLED:
            raise ValueError(f"vector_env must not reset by itself (autoreset_mode={mode}): build it with "
                             "autoreset_mode=gymnasium.vector.AutoresetMode.DISABLED (AgentVecEnv restarts "
                             "finished rows in the same step itself)")
        scale = ObservationScale() if scale is None else scale
        if not isinstance(scale, ObservationScale):
            raise TypeError(f"scale must be an ObservationScale, got {type(scale).__name__}")
        if not isinstance(stagger, bool):
            raise TypeError(f"stagger must be a bool, got {stagger!r}")
        self.venv = vector_env
        self.frame, self.scale, self.stagger = check_frame(frame), scale, stagger
        self.layout: ObservationLayout = nearest_layer(vector_env, "layout").layout
        self.num_rows = int(vector_env.num_envs)
        self.num_slots = int(vector_env.single_observation_space["observation"].shape[0])
        low, high = agent_bounds(self.layout, self.frame, self.scale)
        super().__init__(self.num_rows * self.num_slots, gym.spaces.Box(low, high, dtype=np.float32),
                         gym.spaces.Discrete(NUM_ACTIONS))
        self._actions: np.ndarray | None = None
        self._active = np.zeros((self.num_rows, self.num_slots), dtype=bool)
        self._returns = np.zeros(self.num_envs, dtype=np.float64)
        self._costs = np.zeros(self.num_envs, dtype=np.float64)
        self._lengths = np.zeros(self.num_envs, dtype=np.int64)
        self._t_start = time.time()
        self._was_reset = False

    # ------------------------------------------------------------------ observations
    def _observe(self, raw: dict[str, np.ndarray]) -> np.ndarray:
        rows = agent_rows(raw["observation"], self.layout, self.frame, self.scale)
        return np.ascontiguousarray(rows.reshape(self.num_envs, self.layout.size))

    def description(self) -> dict[str, Any]:
        """The plain description a saved model needs to act again (frame, scale, layout),
        what :func:`uas_sep_env.adapters.sb3.save_model` writes into the ``.zip``."""
        return {"format": DESCRIPTION_FORMAT, "observation": "per_aircraft", "frame": self.frame,
                "scale": self.scale.to_dict(), "observation_size": self.layout.size,
                "num_intruders": self.layout.num_intruders, "actions": NUM_ACTIONS}

    # ------------------------------------------------------------------ reset / step
    def _uniform_options(self) -> dict[str, Any] | None:
        return uniform_options(self._options, "slots", "AgentVecEnv") or None

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> VecEnvObs:
        """Reset every row (with the seed of :meth:`seed` and the options of ``set_options``,
        used once, as in SB3's ``DummyVecEnv``), then stagger the rows (``stagger``).

        ``reset(seed=s, options=o)`` (SuperSuit's ``ConcatVecEnv`` style) is ``seed(s)``,
        ``set_options(o)``, ``reset()``."""
        if seed is not None:
            self.seed(seed)
        if options is not None:
            self.set_options(options)
        options = self._uniform_options()
        seed = self._seeds[0]
        raw, _ = self.venv.reset(seed=None if seed is None else int(seed), options=options)
        self._reset_seeds()
        self._reset_options()
        if self.stagger and self.num_rows > 1:
            raw = self._pre_roll(raw)
        self._was_reset = True
        self._returns[:] = 0.0
        self._costs[:] = 0.0
        self._lengths[:] = 0
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self._active = raw["active"].astype(bool)
        return self._observe(raw)

    def _phase_period(self) -> int:
        """Steps of an episode flown at cruise: spawn window plus the longest route, at most the
        time limit (the rows' shortest)."""
        air = self.venv.unwrapped.airspace
        window = min(float(s.spawn_window_s) for s in air.scenarios if s is not None)
        longest = float(air.route_length_m.max()) / CRUISE_SPEED_MPS
        return max(1, int(min(window + longest, float(air.time_limit_s.min()))))

    def _pre_roll(self, raw: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Fly row ``b`` ``offsets[b]`` hold steps since its last (re)start (module docstring)."""
        offsets = np.arange(self.num_rows) * self._phase_period() // self.num_rows
        longest = int(offsets.max())
        hold = np.full((self.num_rows, self.num_slots), HOLD, dtype=np.int64)
        for t in range(longest + 1):
            restart = offsets == longest - t
            if t > 0 and restart.any():
                raw = self._restart(raw, restart)
            if t == longest:
                break
            raw, _, terminated, truncated, _ = self.venv.step(hold)
            ended = np.asarray(terminated | truncated, dtype=bool)
            if ended.any():
                raw = self._restart(raw, ended)
        return raw

    def _restart(self, raw: dict[str, np.ndarray], rows: np.ndarray) -> dict[str, np.ndarray]:
        first, _ = self.venv.reset(options={"reset_mask": rows})
        return {k: np.where(rows.reshape(-1, *([1] * (np.ndim(v) - 1))), first[k], v) for k, v in raw.items()}

    def step_wait(self) -> VecEnvStepReturn:
        actions = self._pending_actions()
        if actions.size != self.num_envs:
            raise ValueError(f"actions must hold one code per sub-env ({self.num_envs}), got shape {actions.shape}")
        acted = self._active
        raw, _, terminated, truncated, info = self.venv.step(actions.reshape(self.num_rows, self.num_slots))
        ended = np.asarray(terminated, dtype=bool) | np.asarray(truncated, dtype=bool)
        arrived = acted & ~raw["active"].astype(bool)  # a slot flies once per episode: it left by arriving
        done = (~acted | arrived | ended[:, None]).reshape(-1)
        time_limit = (acted & ~arrived & np.asarray(truncated, dtype=bool)[:, None]).reshape(-1)
        reward = info["agent_rewards"].reshape(-1).astype(np.float32)
        cost = info["agent_costs"].reshape(-1)
        final = self._observe(raw)
        if ended.any():
            raw = self._restart(raw, ended)
            obs = self._observe(raw)
        else:
            obs = final
        flat_acted = acted.reshape(-1)
        infos = [{"cost": c, "acted": a, "arrived": r, "TimeLimit.truncated": t} for c, a, r, t in zip(
            cost.tolist(), flat_acted.tolist(), arrived.reshape(-1).tolist(), time_limit.tolist(), strict=True)]
        self._returns += reward
        self._costs += cost
        self._lengths += flat_acted
        self._write_episode_ends(infos, done, final, flat_acted)
        if ended.any():
            self._write_row_stats(infos, info, ended)
        self._active = raw["active"].astype(bool)
        return obs, reward, done, infos

    def _write_episode_ends(self, infos: list[dict[str, Any]], done: np.ndarray, final: np.ndarray,
                            flew: np.ndarray) -> None:
        for i in np.flatnonzero(done).tolist():
            infos[i]["terminal_observation"] = final[i]
        flights = np.flatnonzero(done & flew)
        if flights.size:
            now = round(time.time() - self._t_start, 6)
            for i, r, c, n in zip(flights.tolist(), self._returns[flights].tolist(), self._costs[flights].tolist(),
                                  self._lengths[flights].tolist(), strict=True):
                infos[i]["episode"] = {"r": round(r, 6), "l": n, "t": now, "cost": c}
        self._returns[done] = 0.0
        self._costs[done] = 0.0
        self._lengths[done] = 0

    def _write_row_stats(self, infos: list[dict[str, Any]], info: dict[str, Any], ended: np.ndarray) -> None:
        stats = info.get("episode_stats", {})
        for b in np.flatnonzero(ended).tolist():
            row = {k: np.asarray(v)[b].item() for k, v in stats.items()}
            for i in range(b * self.num_slots, (b + 1) * self.num_slots):
                infos[i]["episode_stats"] = row

    def close(self) -> None:
        self.venv.close()

    # ------------------------------------------------------------------ seeds, attributes
    def seed(self, seed: int | None = None) -> list[int | None]:
        """Row ``b`` gets ``seed + b`` at the next :meth:`reset`; returns each sub-env's row seed
        (``None`` draws a seed, as SB3 does)."""
        if seed is None:
            seed = int(np.random.randint(0, 2**32 - self.num_rows, dtype=np.int64))
        check_seed(seed)
        check_seed(int(seed) + self.num_rows - 1, f"seed + num_rows - 1 (seed={seed})")
        self._seeds = [int(seed) + i // self.num_slots for i in range(self.num_envs)]
        return list(self._seeds)

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The attribute of the vector stack (its nearest layer that has it), once per index."""
        index = self._indices(indices)
        if attr_name in ("frame", "scale", "stagger", "layout", "num_rows", "num_slots"):
            value = getattr(self, attr_name)
        else:
            layer = nearest_layer(self.venv, attr_name)
            if layer is None:
                raise AttributeError(f"no layer of the vector env stack has an attribute {attr_name!r}")
            value = getattr(layer, attr_name)
        return [value for _ in index]

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        """Call a method of the vector stack once for the whole batch; its result per index."""
        self._all(indices, f"env_method({method_name!r})")
        result = self.get_attr(method_name, [0])[0](*method_args, **method_kwargs)
        return [result for _ in range(self.num_envs)]

    def get_images(self) -> list[None]:
        raise NotImplementedError("the vector env does not render; render with `uas-sep render --policy "
                                  "model.zip` or a single UASSep-v0 (render_mode='rgb_array')")


def make_agent_vec_env(num_rows: int, seed: int | None = None, stages: Sequence[Any] = (), stagger: bool = True,
                       frame: str = "world", scale: ObservationScale | None = None,
                       **env_kwargs: Any) -> AgentVecEnv:
    """``num_rows`` batched ``UASSep-v0`` episodes under ``stages``, one SB3 sub-env per flight
    slot (module docstring): ``num_envs = num_rows * N``.

    Args:
        num_rows: Airspace episodes stepped together, an int >= 1.
        seed: Row ``b`` is seeded ``seed + b`` at the first reset (``None``: fresh entropy);
            ``PPO(seed=...)`` reseeds the same way.
        stages: :class:`~uas_sep_env.stages.Stage` objects (``make_threat(...)``,
            ``make_filter(...)``), applied in order, innermost first.
        stagger: Stagger the rows' traffic phases at every reset.
        frame: ``"world"`` (the layout's frame) or ``"ownship"``.
        scale: The frozen observation scale (default :class:`ObservationScale()`).
        **env_kwargs: Keyword arguments of ``UASSep-v0`` (``scenario``, ``reward_fn``,
            ``cost_fn``, ``sensing_range_m``, ``num_intruders``).

    Raises:
        TypeError / ValueError: an argument of the wrong type or outside its range.

    Example:
        >>> from uas_sep_env.adapters.sb3 import make_agent_vec_env
        >>> from uas_sep_env.stages import make_filter, make_threat
        >>> env = make_agent_vec_env(2, seed=0, stages=(make_threat("adversarial", 0.5),
        ...                                             make_filter("action", 0.7)), stagger=False)
        >>> env.num_envs, env.observation_space.shape, env.action_space
        (130, (44,), Discrete(3))
    """
    if isinstance(num_rows, bool) or not isinstance(num_rows, int | np.integer) or num_rows < 1:
        raise ValueError(f"num_rows must be an int >= 1, got {num_rows!r}")
    from uas_sep_env.stages import Stage
    from uas_sep_env.stages.vector import VectorStageWrapper

    if isinstance(stages, Stage) or not isinstance(stages, Sequence) or not all(isinstance(s, Stage) for s in stages):
        raise TypeError(f"stages must be a sequence of uas_sep_env.stages.Stage (one stage: (stage,)), got {stages!r}")
    check_frame(frame)
    register_envs()
    envs = gym.make_vec(ENV_ID, num_envs=int(num_rows), vectorization_mode="vector_entry_point",
                        autoreset_mode=AutoresetMode.DISABLED, **env_kwargs)
    for stage in stages:
        envs = VectorStageWrapper(envs, stage)
    env = AgentVecEnv(envs, frame=frame, scale=scale, stagger=stagger)
    if seed is not None:
        env.seed(seed)
    return env
