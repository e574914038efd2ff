"""Stable-Baselines3 adapters: the joint ``VecEnv`` (here), the per-aircraft one
(:mod:`uas_sep_env.adapters.sb3_agents`, re-exported) and ``.zip`` models loaded without unpickling
(:mod:`uas_sep_env.adapters.sb3_policy`, :mod:`uas_sep_env.adapters.sb3_zip`, re-exported).

**Which to train on.** :func:`make_agent_vec_env` is SB3's standard multi-agent recipe --
parameter sharing, one SB3 sub-env per aircraft (``Box(44)`` -> ``Discrete(3)``, the
aircraft's own reward, its flight as the episode): stock ``PPO("MlpPolicy")`` learns on it.
:func:`make_vec_env` below presents *the whole airspace as one agent* (a ``(N, F)`` Dict
observation, the joint ``MultiDiscrete([3] * N)`` action, the team reward); it is kept for
joint-control experiments and sb3-contrib's ``MaskablePPO``, not as the way to train
per-aircraft separation.

The joint adapter: the package's Gymnasium vector env as a Stable-Baselines3 ``VecEnv``.

``SB3VecEnv(envs)`` takes ``gym.make_vec("UASSep-v0", num_envs, vectorization_mode=
"vector_entry_point", autoreset_mode=AutoresetMode.DISABLED)``, under any stack of
:mod:`uas_sep_env.wrappers.vector` stages, and speaks SB3's ``VecEnv`` API with no per-env
Python loop in a step (the sub-envs are rows of one batched simulator):

* **same-step autoreset** (SB3's semantics): a sub-env whose episode ended this step returns
  the *new* episode's first observation; the final one is ``infos[i]["terminal_observation"]``
  (a ``{"observation", "active"}`` dict like every observation) and
  ``infos[i]["TimeLimit.truncated"]`` says whether the time limit ended it. Built on the
  vector env's ``autoreset_mode=DISABLED`` and ``reset(options={"reset_mask": done})``,
  which the stage wrappers honour (a restarted row's stage state restarts with it);
* ``infos[i]["episode"]`` at an episode's end, as SB3's ``Monitor`` writes it (``r`` return,
  ``l`` length in steps, ``t`` seconds since construction) plus ``nmac_count`` and ``cost``
  (the episode's team cost), and ``infos[i]["episode_stats"]`` (every statistic of
  ``UASSep-v0``; filter rates under ``<report_key>_episode``). So ``env_is_wrapped(Monitor)``
  is true and SB3's ``evaluate_policy`` and loggers read real episode returns;
* per-step ``infos[i]``: row ``i`` of the vector env's info (``cost``, ``agent_rewards``,
  ``agent_costs``, ``active``, ``intruder_ids``, ``nmac_count``, filter reports, ...);
* :meth:`SB3VecEnv.action_masks` for sb3-contrib's ``MaskablePPO`` on ``MultiDiscrete([3] * N)``:
  ``(num_envs, 3 N)`` bool, aircraft not flying may only hold (their codes are ignored
  anyway; masking removes that noise from the policy gradient);
* ``seed`` (sub-env ``i`` gets ``seed + i`` at the next reset: it then replays a single
  ``UASSep-v0`` reset with that seed, autoresets included), ``get_attr`` / ``set_attr`` /
  ``env_method`` / ``env_is_wrapped`` on the vector stack (one object for all sub-envs).

:func:`make_vec_env` builds the vector env, the threat model and the filter by their registry
names in one call.
"""

from __future__ import annotations

import functools
import time
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode

from uas_sep_env.adapters.registration import ENV_ID, register_envs
from uas_sep_env.adapters.vector_layers import nearest_layer, uniform_options
from uas_sep_env.constants import NUM_ACTIONS
from uas_sep_env.simulator.core import check_seed
from uas_sep_env.stages import make_filter, make_threat, stage_class, stage_names
from uas_sep_env.validation import check_choice, check_unit_interval

try:
    from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn
except ImportError as error:  # pragma: no cover - depends on the installation
    raise ImportError("uas_sep_env.adapters.sb3 needs Stable-Baselines3: pip install 'uas-sep-env[sb3]'") from error

from uas_sep_env.adapters.sb3_agents import AgentVecEnv, make_agent_vec_env  # noqa: E402
from uas_sep_env.adapters.sb3_batched import BatchedVecEnv  # noqa: E402
from uas_sep_env.adapters.sb3_policy import SB3ActorPolicy, SB3Policy, load_sb3_policy  # noqa: E402
from uas_sep_env.adapters.sb3_zip import save_model  # noqa: E402

__all__ = ["AgentVecEnv", "SB3ActorPolicy", "SB3Policy", "SB3VecEnv", "load_sb3_policy", "make_agent_vec_env",
           "make_vec_env", "save_model", "split_info"]

HOLD = 1


def _row(value: Any, i: int, num_envs: int) -> Any:
    if isinstance(value, dict):
        return _split_dict(value, i, num_envs)
    if isinstance(value, np.ndarray) and value.ndim >= 1 and value.shape[0] == num_envs:
        row = value[i]
        return row.item() if row.ndim == 0 else row
    return value


def _split_dict(info: dict[str, Any], i: int, num_envs: int) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in info.items():
        if key.startswith("_"):
            continue
        mask = info.get(f"_{key}")
        if mask is None or bool(mask[i]):
            out[key] = _row(value, i, num_envs)
    return out


def split_info(info: dict[str, Any], num_envs: int) -> list[dict[str, Any]]:
    """A Gymnasium vector info dict as one dict per sub-env (SB3's layout).

    Arrays with a leading ``num_envs`` axis give their row (0-d rows as Python scalars),
    nested dicts are split alike, and a key ``k`` masked by ``info["_k"]`` (the vector-info
    convention) appears only in the sub-envs the mask selects. Rows are views, not copies.
    """
    return [_split_dict(info, i, num_envs) for i in range(num_envs)]


class SB3VecEnv(BatchedVecEnv):
    """A Stable-Baselines3 ``VecEnv`` over a ``UASSep-v0`` Gymnasium vector stack (module
    docstring).

    Observations are ``UASSep-v0``'s Dict (``observation`` ``(num_envs, N, F)`` float32 in
    physical units, ``active`` ``(num_envs, N)`` int8): use ``"MultiInputPolicy"``, and
    normalise (``VecNormalize(env, norm_obs_keys=["observation"])``) or scale in the policy.
    Actions ``(num_envs, N)`` codes in {0, 1, 2}; rewards ``(num_envs,)`` float32 team sums.

    Args:
        vector_env: ``gym.make_vec("UASSep-v0", ..., vectorization_mode="vector_entry_point",
            autoreset_mode=AutoresetMode.DISABLED)`` or a vector stage wrapper of it.

    Raises:
        TypeError: not a Gymnasium vector env of ``UASSep-v0``.
        ValueError: the vector env resets by itself (``autoreset_mode`` is not ``DISABLED``).
    """

    def __init__(self, vector_env: gym.vector.VectorEnv) -> None:
        if not isinstance(vector_env, gym.vector.VectorEnv):
            raise TypeError(f"vector_env must be a Gymnasium VectorEnv, got {type(vector_env).__name__}; "
                            "build it with uas_sep_env.adapters.sb3.make_vec_env or gym.make_vec('UASSep-v0', ...)")
        base = vector_env.unwrapped
        space = vector_env.single_observation_space
        if not (hasattr(base, "airspace") and isinstance(space, gym.spaces.Dict)
                and {"observation", "active"} <= set(space.spaces)):
            raise TypeError("vector_env must be gym.make_vec('UASSep-v0', ..., vectorization_mode="
                            "'vector_entry_point') or a vector wrapper of it")
        mode = getattr(base, "autoreset_mode", None)
        if mode != AutoresetMode.DISABLED:
            raise ValueError(f"vector_env must not reset by itself (autoreset_mode={mode}): build it with "
                             "gym.make_vec('UASSep-v0', num_envs=..., vectorization_mode='vector_entry_point', "
                             "autoreset_mode=gymnasium.vector.AutoresetMode.DISABLED); SB3VecEnv resets "
                             "finished sub-envs in the same step itself")
        self.venv = vector_env
        self._n = int(space["observation"].shape[0])
        super().__init__(vector_env.num_envs, space, vector_env.single_action_space)
        self._actions: np.ndarray | None = None
        self._active = np.zeros((self.num_envs, self._n), dtype=bool)
        self._returns = np.zeros(self.num_envs, dtype=np.float64)
        self._costs = np.zeros(self.num_envs, dtype=np.float64)
        self._lengths = np.zeros(self.num_envs, dtype=np.int64)
        self._t_start = time.time()
        self._was_reset = False

    # ------------------------------------------------------------------ reset / step
    def _uniform_options(self) -> dict[str, Any]:
        return uniform_options(self._options, "rows", "SB3VecEnv")

    def reset(self) -> VecEnvObs:
        """Reset every sub-env (with the seeds of :meth:`seed` / options of ``set_options``,
        used once, as in SB3's ``DummyVecEnv``)."""
        options = self._uniform_options()
        seeds = list(self._seeds)
        if all(s is None for s in seeds):
            obs, info = self.venv.reset(options=options or None)
        elif all(s is not None for s in seeds) and seeds == list(range(seeds[0], seeds[0] + self.num_envs)):
            obs, info = self.venv.reset(seed=int(seeds[0]), options=options or None)
        else:  # per-sub-env seeds: a partial reset of every row (after a first full reset)
            if not self._was_reset:
                self.venv.reset()
            everyone = np.ones(self.num_envs, dtype=bool)
            obs, info = self.venv.reset(seed=seeds, options={**options, "reset_mask": everyone})
        self._reset_seeds()
        self._reset_options()
        self._was_reset = True
        self._returns[:] = 0.0
        self._costs[:] = 0.0
        self._lengths[:] = 0
        self.reset_infos = split_info(info, self.num_envs)
        self._active = np.asarray(obs["active"], dtype=bool)
        return {k: np.array(v) for k, v in obs.items()}

    def step_wait(self) -> VecEnvStepReturn:
        actions = self._pending_actions()
        obs, reward, terminated, truncated, info = self.venv.step(actions)
        terminated, truncated = np.asarray(terminated, dtype=bool), np.asarray(truncated, dtype=bool)
        dones = terminated | truncated
        self._returns += reward
        self._costs += info["cost"]
        self._lengths += 1
        infos = split_info(info, self.num_envs)
        for i, (term, trunc) in enumerate(zip(terminated.tolist(), truncated.tolist(), strict=True)):
            infos[i]["TimeLimit.truncated"] = trunc and not term
        if dones.any():
            now = round(time.time() - self._t_start, 6)
            for i in np.flatnonzero(dones).tolist():
                infos[i]["terminal_observation"] = {k: np.array(v[i]) for k, v in obs.items()}
                stats = infos[i].get("episode_stats", {})
                infos[i]["episode"] = {"r": round(float(self._returns[i]), 6), "l": int(self._lengths[i]),
                                       "t": now, "nmac_count": int(stats.get("nmac_count", -1)),
                                       "cost": float(self._costs[i])}
            first, reset_info = self.venv.reset(options={"reset_mask": dones})
            out = {k: np.where(dones.reshape(-1, *([1] * (np.ndim(v) - 1))), first[k], v) for k, v in obs.items()}
            for i, row_info in enumerate(split_info(reset_info, self.num_envs)):
                if dones[i]:
                    self.reset_infos[i] = row_info
            self._returns[dones] = 0.0
            self._costs[dones] = 0.0
            self._lengths[dones] = 0
        else:
            out = {k: np.array(v) for k, v in obs.items()}  # copies: callers may write into them
        self._active = np.asarray(out["active"], dtype=bool)
        return out, np.asarray(reward, dtype=np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    # ------------------------------------------------------------------ masks
    def action_masks(self) -> np.ndarray:
        """``(num_envs, 3 N)`` bool masks for ``MaskablePPO``, slot-major (``[slot 0: codes 0,
        1, 2, slot 1: ...]``): flying aircraft may use every code, the others only hold."""
        masks = np.repeat(self._active[:, :, None], NUM_ACTIONS, axis=2)
        masks[:, :, HOLD] = True
        return masks.reshape(self.num_envs, self._n * NUM_ACTIONS)

    def _row_mask(self, i: int) -> np.ndarray:
        return self.action_masks()[i]

    # ------------------------------------------------------------------ seeds, attributes
    def seed(self, seed: int | None = None) -> list[int | None]:
        """Sub-env ``i`` gets ``seed + i`` at the next :meth:`reset` (ints in ``[0, 2**32)``;
        ``None`` draws one, as SB3 does)."""
        if seed is not None:
            check_seed(seed)
            check_seed(int(seed) + self.num_envs - 1, f"seed + num_envs - 1 (seed={seed})")
        return list(super().seed(None if seed is None else int(seed)))

    def _find(self, name: str) -> Any:
        return nearest_layer(self.venv, name)

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The attribute of the vector stack (the nearest layer that has it), once per index;
        ``"action_masks"`` gives each sub-env's own mask function."""
        index = self._indices(indices)
        if attr_name == "action_masks":
            return [functools.partial(self._row_mask, i) for i in index]
        layer = self._find(attr_name)
        if layer is None:
            raise AttributeError(f"no layer of the vector env stack has an attribute {attr_name!r}")
        value = getattr(layer, attr_name)
        return [value for _ in index]

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        """``"action_masks"``: each selected sub-env's mask; any other method of the vector
        stack is called once for the whole batch (``indices`` must select every sub-env) and
        its result returned for each."""
        if method_name == "action_masks":
            masks = self.action_masks()
            return [masks[i] for i in self._indices(indices)]
        index = self._all(indices, f"env_method({method_name!r})")
        result = self.get_attr(method_name, [0])[0](*method_args, **method_kwargs)
        return [result for _ in index]

    def get_images(self) -> list[None]:
        raise NotImplementedError("the vector env does not render; render a single UASSep-v0 "
                                  "(gym.make('UASSep-v0', render_mode='rgb_array'))")


def _check_names(model: Any, filter: Any) -> None:
    stage_class(check_choice(model, "model", stage_names("threat")), "threat")
    check_choice(filter, "filter", ("none", *stage_names("observation_filter"), *stage_names("action_filter")))


def make_vec_env(num_envs: int, seed: int | None = None, R: float = 0.0, model: str = "adversarial",
                 filter: str = "none", R_max: float = 0.7, scale_observations: bool = False,
                 **env_kwargs: Any) -> SB3VecEnv:
    """``num_envs`` ``UASSep-v0`` sub-envs under a threat model and a safety filter, as an SB3
    ``VecEnv``.

    Args:
        num_envs: Sub-envs (rows of one batched simulator), an int >= 1.
        seed: Sub-env ``i`` replays ``UASSep-v0`` seeded ``seed + i`` (ints in
            ``[0, 2**32)``); ``None``: fresh entropy.
        R: Threat intensity in [0, 1]; ``0`` applies no threat stage (nominal observations).
        model: The threat model's registry name (``"adversarial"``, ``"contamination"``,
            ``"uniform"``, ... : ``stage_names("threat")``).
        filter: ``"none"`` or a filter's registry name (``"observation"``, ``"action"``, ...).
        R_max: The filter's assumed bound on ``R`` (used when ``filter`` is not ``"none"``).
        scale_observations: Divide observations by the layout's scale (outermost, after the
            stages; :mod:`uas_sep_env.adapters.scaling`), so SB3's MLPs see inputs in ``[-1, 1]``.
        **env_kwargs: Keyword arguments of ``UASSep-v0`` (``scenario``, ``reward_fn``, ...).

    Raises:
        TypeError / ValueError: an argument of the wrong type or outside its range, or an
            unknown name (the message lists the registered ones).

    Example:
        >>> from uas_sep_env.adapters.sb3 import make_vec_env
        >>> env = make_vec_env(4, seed=0, R=0.5, filter="action")
        >>> obs = env.reset()
        >>> obs["observation"].shape, env.action_masks().shape
        ((4, 65, 44), (4, 195))
    """
    if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
        raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
    R = check_unit_interval(R, "R")
    _check_names(model, filter)
    register_envs()
    from uas_sep_env.stages.vector import VectorStageWrapper

    envs = gym.make_vec(ENV_ID, num_envs=int(num_envs), vectorization_mode="vector_entry_point",
                        autoreset_mode=AutoresetMode.DISABLED, **env_kwargs)
    if R > 0.0:
        envs = VectorStageWrapper(envs, make_threat(model, R))
    if filter != "none":
        envs = VectorStageWrapper(envs, make_filter(filter, R_max))
    if scale_observations:
        from uas_sep_env.adapters.scaling import VectorScaleObservation

        envs = VectorScaleObservation(envs)
    env = SB3VecEnv(envs)
    if seed is not None:
        env.seed(seed)
    return env
