"""The BenchMARL task's side that needs only torch and torchrl (importable in any environment):
the task config, the env factory and its transforms, episode records, and the exported policy
usable without BenchMARL. :mod:`uas_sep_env.adapters.benchmarl` is the public module (it re-exports
these and loads the BenchMARL classes of :mod:`uas_sep_env.adapters._benchmarl_task` on first use); this
split keeps the two free of an import cycle.
"""

from __future__ import annotations

import io
import math
import pickle
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.data import Bounded, Composite
from torchrl.envs import Compose, EnvBase, ObservationNorm, Transform, TransformedEnv

from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv
from uas_sep_env.agent_observation import (
    FRAMES,
    ObservationScale,
    agent_bounds,
    agent_rows,
    check_frame,
    to_frame,
)
from uas_sep_env.baselines.policies import Policy
from uas_sep_env.constants import MAX_SPEED_MPS, NUM_ACTIONS
from uas_sep_env.keys import (
    AGENT_DONE_KEY,
    AGENT_INFO,
    AGENT_TERMINATED_KEY,
    AGENTS,
    INFO,
    OBSERVATION_KEY,
)
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.reward import SeparationReward

__all__ = [
    "UASSepTaskConfig", "PerAircraftDone", "FlattenAgentInfo", "AgentObservation",
    "observation_transform", "base_env",
    "make_env", "episode_records", "summarize_episodes", "EPISODE_METRICS", "BenchMARLPolicy", "ExportError",
    "EXPORT_FORMAT", "shipped_policy_path", "load_shipped_policy",
]

EPISODE_METRICS = ("nmac_count", "mean_min_separation_m", "completed_fraction", "mean_delay_s",
                   "mean_delay_fraction", "flights_completed", "episode_cost", "time_s")
"""Episode statistics read from the root ``"info"`` group at the step an episode ends."""

FILTERS = ("observation", "action")


# ---------------------------------------------------------------------------- task config
@dataclass
class UASSepTaskConfig:
    """The task's configuration (the BenchMARL task yaml / ``task.config`` dict).

    Attributes:
        scenario: ``None`` (the default scenario, 65 flights), a path to a ``.toml``/``.json``
            scenario, a :class:`~uas_sep_env.scenario.Scenario` or a scenario source.
        sensing_range_m: Remote ID range (m).
        num_intruders: Intruder slots ``K`` per observation row.
        max_steps: Evaluation rollout length in 1 s steps; ``None`` = the scenario's
            ``time_limit_s`` (no episode is ever cut).
        nmac_entry_penalty, slow_flight_weight, fast_flight_weight: The optional terms of
            :class:`~uas_sep_env.reward.SeparationReward` (0 = the env's default reward).
        degradation_R: GNSS degradation intensity in ``[0, 1]``; ``None`` = nominal.
        degradation_model: Threat model name (``uas_sep_env.stages.stage_names("threat")``).
        filter: ``None``, ``"observation"`` (worst-case observation filter) or ``"action"``
            (DT-CBF action filter), applied after the degradation.
        R_max: The filter's assumed degradation bound (needed with ``filter``).
        normalize_observation: Scale ``("agents", "observation")`` before the policy (after
            the stages, which see metres): in the world frame by the layout's per-column
            scale, in the ownship frame by the frozen ``ObservationScale()``.
        observation_frame: ``"world"`` (the env's rows: relative east/north, absolute
            headings) or ``"ownship"`` (:func:`uas_sep_env.agent_observation.to_frame`:
            intruder position and velocity in the own heading's frame, the frame and frozen
            scale of ``uas_sep_env.adapters.sb3.make_agent_vec_env(frame="ownship")``).
    """

    scenario: Any = None
    sensing_range_m: float = 750.0
    num_intruders: int = 8
    max_steps: int | None = None
    nmac_entry_penalty: float = 0.0
    slow_flight_weight: float = 0.0
    fast_flight_weight: float = 0.0
    degradation_R: float | None = None
    degradation_model: str = "adversarial"
    filter: str | None = None
    R_max: float | None = None
    normalize_observation: bool = True
    observation_frame: str = "world"

    def __post_init__(self) -> None:
        check_frame(self.observation_frame)
        if self.max_steps is not None and (isinstance(self.max_steps, bool) or not isinstance(self.max_steps, int)
                                           or self.max_steps < 1):
            raise ValueError(f"max_steps must be None or an int >= 1, got {self.max_steps!r}")
        if self.filter is not None and self.filter not in FILTERS:
            raise ValueError(f"filter must be None, 'observation' or 'action', got {self.filter!r}")
        if self.filter is not None and self.R_max is None:
            raise ValueError(f"filter={self.filter!r} needs R_max (the assumed degradation bound)")
        if self.filter is None and self.R_max is not None:
            raise ValueError("R_max is set but filter is None; name the filter ('observation' or 'action')")
        if not isinstance(self.normalize_observation, bool):
            raise TypeError(f"normalize_observation must be a bool, got {self.normalize_observation!r}")
        if self.degradation_R is not None:
            from uas_sep_env.stages import stage_names

            if self.degradation_model not in stage_names("threat"):
                raise ValueError(f"degradation_model must be one of {sorted(stage_names('threat'))}, "
                                 f"got {self.degradation_model!r}")
        SeparationReward(nmac_entry_penalty=self.nmac_entry_penalty, slow_flight_weight=self.slow_flight_weight,
                         fast_flight_weight=self.fast_flight_weight)  # validates the weights
        self.stage_transforms()  # validates R / R_max (ranges, types) now rather than at env creation

    @classmethod
    def from_dict(cls, config: Mapping[str, Any] | None) -> UASSepTaskConfig:
        """Validate a ``task.config`` dict (unknown keys raise a ``ValueError``)."""
        config = dict(config or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(config) - known)
        if unknown:
            raise ValueError(f"unknown uas_sep task config keys {unknown}; known: {sorted(known)}")
        return cls(**config)

    def to_dict(self) -> dict[str, Any]:
        """The dict BenchMARL stores as ``task.config`` (shallow: a ``Scenario`` stays one)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def reward_fn(self) -> SeparationReward | None:
        """The reward function (``None`` = the env's default)."""
        if not (self.nmac_entry_penalty or self.slow_flight_weight or self.fast_flight_weight):
            return None
        return SeparationReward(nmac_entry_penalty=self.nmac_entry_penalty,
                                slow_flight_weight=self.slow_flight_weight,
                                fast_flight_weight=self.fast_flight_weight)

    def stage_transforms(self) -> list[Transform]:
        """The stage stack: degradation (if ``degradation_R``), then the filter (if any)."""
        from uas_sep_env.stages.transforms import (
            CBFActionFilterTransform,
            GNSSDegradationTransform,
            ObservationFilterTransform,
        )

        out: list[Transform] = []
        if self.degradation_R is not None:
            out.append(GNSSDegradationTransform(self.degradation_R, model=self.degradation_model))
        if self.filter == "observation":
            out.append(ObservationFilterTransform(self.R_max))
        elif self.filter == "action":
            out.append(CBFActionFilterTransform(self.R_max))
        return out


def make_env(config: UASSepTaskConfig, num_envs: int, seed: int | None = None,
             device: torch.device | str = "cpu") -> EnvBase:
    """The env of a task config: ``UASSepTorchEnv`` (``num_envs`` rows, row ``b`` seeded
    ``seed + b``) inside the config's stage stack. Stage draws follow the env seed.

    The BenchMARL-only transforms (:class:`PerAircraftDone`, observation scaling) are added by
    the task (:meth:`UASSepClass.get_env_transforms`), not here.
    """
    base = UASSepTorchEnv(num_envs=num_envs, scenario=config.scenario, sensing_range_m=config.sensing_range_m,
                          num_intruders=config.num_intruders, reward_fn=config.reward_fn(), device=device,
                          seed=seed)
    stages = config.stage_transforms()
    return TransformedEnv(base, Compose(*stages)) if stages else base


def base_env(env: EnvBase) -> UASSepTorchEnv:
    """The :class:`UASSepTorchEnv` under any stack of :class:`TransformedEnv`."""
    inner: Any = env
    while isinstance(inner, TransformedEnv):
        inner = inner.base_env
    if not isinstance(inner, UASSepTorchEnv):
        raise TypeError(f"expected a UASSepTorchEnv (possibly transformed), got {type(inner).__name__}")
    return inner


def observation_scaling(layout: ObservationLayout) -> ObservationNorm:
    """``("agents", "observation") * (1 / layout.scale())``: physical units to roughly [-1, 1]."""
    scale = torch.as_tensor(layout.scale(), dtype=torch.float32)
    return ObservationNorm(loc=torch.zeros_like(scale), scale=1.0 / scale, in_keys=[OBSERVATION_KEY],
                           standard_normal=False)


def observation_transform(config: UASSepTaskConfig, env: EnvBase) -> Transform | None:
    """The policy-side observation map of ``config`` for ``env`` (its stages in place):
    world frame -> :func:`observation_scaling` (or ``None`` unscaled); ownship frame ->
    :class:`AgentObservation` (frozen ``ObservationScale()``, or none unscaled)."""
    layout = base_env(env).layout
    if config.observation_frame == "world":
        return observation_scaling(layout) if config.normalize_observation else None
    scale = ObservationScale() if config.normalize_observation else None
    return AgentObservation(layout, config.observation_frame, scale)


def _spec_layout(layout: ObservationLayout, low: torch.Tensor, high: torch.Tensor) -> ObservationLayout:
    """``layout`` with the position and speed margins that make its bounds ``(low, high)``'s
    (the margins a stage stack widened the spec by), for :func:`agent_bounds`."""
    high = high.reshape(-1, layout.size)[0]
    column = layout.own_size + layout.intruder_index("rel_east")
    position_margin = max(0.0, float(high[column]) - layout.sensing_range_m)
    speed_margin = max(0.0, float(high[layout.own_index("speed")]) - MAX_SPEED_MPS)
    return replace(layout, position_margin_m=position_margin, speed_margin_mps=speed_margin)


UNIT_SCALE = ObservationScale(speed_mps=1.0, heading_rad=1.0, distance_to_goal_m=1.0, position_m=1.0)
"""Divisors of one: :class:`AgentObservation` in physical units."""


class AgentObservation(Transform):
    """``("agents", "observation")`` rows ``(B, N, F)`` (metres, world frame) to the rows a
    per-aircraft policy reads: :func:`~uas_sep_env.agent_observation.agent_rows` (``frame``,
    then ``/ scale``), the same map as ``uas_sep_env.adapters.sb3.make_agent_vec_env``; nothing is
    clipped. The spec's bounds become :func:`~uas_sep_env.agent_observation.agent_bounds` of
    the incoming bounds (a stage-widened spec stays widened).

    Args:
        layout: The env's observation layout.
        frame: ``"world"`` or ``"ownship"``.
        scale: The frozen divisors; ``None`` = :data:`UNIT_SCALE` (physical units).
    """

    def __init__(self, layout: ObservationLayout, frame: str = "ownship",
                 scale: ObservationScale | None = None) -> None:
        super().__init__(in_keys=[OBSERVATION_KEY], out_keys=[OBSERVATION_KEY])
        if not isinstance(layout, ObservationLayout):
            raise TypeError(f"layout must be an ObservationLayout, got {type(layout).__name__}")
        if scale is not None and not isinstance(scale, ObservationScale):
            raise TypeError(f"scale must be an ObservationScale or None, got {type(scale).__name__}")
        self.layout, self.frame = layout, check_frame(frame)
        self.scale = UNIT_SCALE if scale is None else scale

    def divisors(self) -> torch.Tensor:
        """``(F,)`` float32 divisors applied after the frame."""
        return torch.as_tensor(self.scale.vector(self.layout, self.frame))

    def _apply_transform(self, observation: torch.Tensor) -> torch.Tensor:
        return agent_rows(observation, self.layout, self.frame, self.scale)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        spec = observation_spec[OBSERVATION_KEY]
        layout = _spec_layout(self.layout, spec.space.low, spec.space.high)
        low, high = (torch.as_tensor(x, device=spec.device).expand(spec.shape)
                     for x in agent_bounds(layout, self.frame, self.scale))
        observation_spec[OBSERVATION_KEY] = Bounded(low, high, shape=spec.shape, dtype=spec.dtype,
                                                    device=spec.device)
        return observation_spec


# ---------------------------------------------------------------------------- per-aircraft done
class PerAircraftDone(Transform):
    """Copy ``("agents", "info", "done" | "terminated")`` ``(B, N, 1)`` bool to
    ``("agents", "done" | "terminated")``, declared in the *observation* spec.

    BenchMARL's PPO reads ``("next", group, "done" | "terminated")`` for GAE and, if they are
    missing, broadcasts the root done to every agent -- which would let an arrived aircraft's
    value bootstrap through its empty slot until the whole episode ends. The copies end each
    aircraft's trajectory at its arrival; being observations, they never reset the row.
    Excluded from the policy's inputs by :meth:`UASSepClass.observation_spec`.
    """

    SOURCES = (AGENT_DONE_KEY, AGENT_TERMINATED_KEY)
    TARGETS = ((AGENTS, "done"), (AGENTS, "terminated"))

    def __init__(self) -> None:
        super().__init__(in_keys=list(self.SOURCES), out_keys=list(self.TARGETS))

    def _apply_transform(self, value: torch.Tensor) -> torch.Tensor:
        return value.clone()

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        for source, target in zip(self.SOURCES, self.TARGETS, strict=True):
            observation_spec[target] = observation_spec[source].clone()
        return observation_spec


class FlattenAgentInfo(Transform):
    """Flatten the nested groups under ``("agents", "info")`` (stage reports such as
    ``("agents", "info", "cbf", "slack")``, Remote ID quantities) to single-level entries
    ``("agents", "info", "cbf_slack")`` on the env's outputs, and re-nest them on the way in
    (an action filter reads its own ``slack`` at decision time).

    BenchMARL's logger averages every entry of ``("next", group, "info")`` with
    ``value.mean().item()``, which fails on a nested tensordict.
    """

    def __init__(self) -> None:
        super().__init__(in_keys=[], out_keys=[])
        self._nested: dict[str, tuple[str, ...]] = {}

    @staticmethod
    def _flat_names(group: Any, prefix: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], str]]:
        out = []
        for key in group.keys(include_nested=True, leaves_only=True):
            path = (*prefix, *((key,) if isinstance(key, str) else key))
            out.append((path, "_".join(path)))
        return out

    def _flatten(self, tensordict: TensorDictBase) -> TensorDictBase:
        info = tensordict.get(AGENT_INFO, None)
        if info is None:
            return tensordict
        for key in list(info.keys()):
            value = info.get(key)
            if isinstance(value, TensorDictBase):
                for path, flat in self._flat_names(value, (key,)):
                    info.set(flat, value.get(path[1:]))
                    self._nested[flat] = path
                del info[key]
        return tensordict

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._flatten(next_tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._flatten(tensordict_reset)

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        info = tensordict.get(AGENT_INFO, None)
        if info is None or not self._nested:
            return tensordict
        present = [(flat, path) for flat, path in self._nested.items() if flat in info.keys()]
        if not present:
            return tensordict
        tensordict = tensordict.clone(False)
        for flat, path in present:
            tensordict.set((*AGENT_INFO, *path), tensordict.get((*AGENT_INFO, flat)))
        return tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        if AGENT_INFO not in observation_spec.keys(True):
            return observation_spec
        info = observation_spec[AGENT_INFO]
        for key in list(info.keys()):
            value = info[key]
            if isinstance(value, Composite):
                for path, flat in self._flat_names(value, (key,)):
                    info[flat] = value[path[1:]].clone()
                    self._nested[flat] = path
                del info[key]
        return observation_spec


# ---------------------------------------------------------------------------- episode metrics
def episode_records(rollout: TensorDictBase) -> list[dict[str, float]]:
    """Episode statistics of a rollout: one dict per episode ended in it.

    Args:
        rollout: A tensordict with batch dims ``(..., T)`` (time last) holding
            ``("next", "done")`` and ``("next", "info", ...)`` -- a BenchMARL collection
            batch ``(B, T)`` or one evaluation rollout ``(T,)``.

    Returns:
        For every ``(row, t)`` where ``("next", "done")`` is set, ``{metric: value}`` for the
        metrics of :data:`EPISODE_METRICS` (``nmac_count`` and ``flights_completed`` as
        counts, separations in m, delays in s, ``completed_fraction`` in [0, 1]) plus
        ``truncated`` (1.0 if the time limit ended it), in row-major order.
    """
    done = rollout.get(("next", "done")).squeeze(-1)
    if not bool(done.any()):
        return []
    info = rollout.get(("next", INFO))
    truncated = rollout.get(("next", "truncated")).squeeze(-1)
    columns = {k: info.get(k)[done].to(torch.float64).tolist() for k in EPISODE_METRICS}
    columns["truncated"] = truncated[done].to(torch.float64).tolist()
    count = len(columns["truncated"])
    return [{k: v[i] for k, v in columns.items()} for i in range(count)]


def summarize_episodes(records: Sequence[Mapping[str, float]]) -> dict[str, tuple[float, float]]:
    """``metric -> (mean, standard error)`` over episode records (NaN values skipped; the
    SE is NaN with fewer than two values)."""
    out: dict[str, tuple[float, float]] = {}
    if not records:
        return out
    for name in records[0]:
        values = [float(r[name]) for r in records if math.isfinite(float(r[name]))]
        if not values:
            out[name] = (math.nan, math.nan)
            continue
        mean = sum(values) / len(values)
        if len(values) < 2:
            out[name] = (mean, math.nan)
            continue
        var = sum((v - mean) ** 2 for v in values) / (len(values) - 1)
        out[name] = (mean, math.sqrt(var / len(values)))
    return out


def cut_at_first_done(rollout: TensorDictBase) -> TensorDictBase:
    """A ``(T,)`` rollout up to and including its first root done (all of it if none)."""
    done = rollout.get(("next", "done")).reshape(rollout.batch_size[0], -1).any(-1)
    index = done.nonzero()
    return rollout if index.numel() == 0 else rollout[: int(index[0, 0]) + 1]


# ---------------------------------------------------------------------------- exported policies
EXPORT_FORMAT = 2
"""Version of the exported-policy dictionary (2 adds ``"frame"``; format-1 files, which
have none, are world-frame exports and still load)."""

READ_FORMATS = (1, 2)

SHIPPED_POLICY = "benchmarl_ippo.pt"

_ACTIVATIONS: dict[str, type[nn.Module]] = {"Tanh": nn.Tanh, "ReLU": nn.ReLU, "ELU": nn.ELU,
                                            "LeakyReLU": nn.LeakyReLU, "GELU": nn.GELU, "SiLU": nn.SiLU}


class ExportError(ValueError):
    """An exported policy file is unreadable, tampered with, or does not match the env."""


def _layout_signature(layout: ObservationLayout) -> dict[str, Any]:
    from uas_sep_env.baselines.ppo import layout_signature

    return layout_signature(layout)


def _digest(state: Mapping[str, torch.Tensor], scale: torch.Tensor, frame: str) -> str:
    """The export's SHA-256: weights, scale and (other than the world frame, so world-frame
    exports keep their format-1 digest) the frame's index in :data:`FRAMES`."""
    from uas_sep_env.baselines.ppo import state_digest

    extra = () if frame == "world" else (torch.tensor([FRAMES.index(frame)], dtype=torch.int64),)
    return state_digest(state, scale, *extra)


def build_mlp(sizes: Sequence[int], activation: str) -> nn.Sequential:
    """``Linear(sizes[0], sizes[1]), act, ..., Linear(sizes[-2], sizes[-1])`` (no final act)."""
    if activation not in _ACTIVATIONS:
        raise ExportError(f"activation {activation!r} is not supported; choose from {sorted(_ACTIVATIONS)}")
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layers.append(nn.Linear(int(a), int(b)))
        if i < len(sizes) - 2:
            layers.append(_ACTIVATIONS[activation]())
    return nn.Sequential(*layers)


class BenchMARLPolicy(Policy):
    """A BenchMARL-trained shared MLP actor as a package :class:`~uas_sep_env.baselines.Policy`
    (plain torch: no BenchMARL needed to fly it).

    ``act`` puts the ``(..., N, F)`` physical-unit rows in ``frame``
    (:func:`~uas_sep_env.agent_observation.to_frame`), divides them by ``scale`` (the task's
    observation scaling, ones if none), runs ``network`` (``F`` -> 3 logits, applied per
    aircraft) and takes the most probable code (BenchMARL's deterministic evaluation).
    Callable on a TensorDict with ``("agents", "observation")``, so
    ``uas_sep_env.apps.evaluation.evaluate(policy, episodes=100, seed=0)`` scores it.

    Args:
        network: ``nn.Sequential`` of ``Linear`` layers and activations, ``F`` -> 3.
        scale: ``(F,)`` positive per-column divisor.
        layout: The env's observation layout (its size must match ``F``).
        metadata: Plain JSON-like data (algorithm, versions, budget, config, ...).
        frame: ``"world"`` (default) or ``"ownship"``, the task's ``observation_frame``.
    """

    name = "benchmarl"

    def __init__(self, network: nn.Sequential, scale: torch.Tensor, layout: ObservationLayout,
                 metadata: dict[str, Any] | None = None, frame: str = "world") -> None:
        super().__init__(layout)
        self.frame = check_frame(frame)
        linears = [m for m in network if isinstance(m, nn.Linear)]
        if not linears or linears[0].in_features != layout.size or linears[-1].out_features != NUM_ACTIONS:
            raise ValueError(f"network must map {layout.size} features to {NUM_ACTIONS} logits")
        scale = torch.as_tensor(scale, dtype=torch.float32).reshape(-1)
        if scale.numel() != layout.size or not bool((scale > 0).all()) or not bool(torch.isfinite(scale).all()):
            raise ValueError(f"scale must be {layout.size} finite positive numbers")
        self.network = network.eval()
        self.scale = scale
        self.metadata = dict(metadata or {})
        if "algorithm" in self.metadata:
            self.name = f"benchmarl-{self.metadata['algorithm']}"

    def logits(self, observation: torch.Tensor) -> torch.Tensor:
        """``(..., N, F)`` physical units -> ``(..., N, 3)`` logits."""
        scale = self.scale.to(observation.device)
        rows = to_frame(observation.to(torch.float32), self.layout, self.frame)
        with torch.no_grad():
            return self.network(rows / scale)

    def act(self, observation: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
        return self.logits(observation).argmax(-1)

    def state(self) -> dict[str, Any]:
        """The exported dictionary (see :meth:`save`)."""
        sizes = [m.in_features for m in self.network if isinstance(m, nn.Linear)]
        sizes.append(NUM_ACTIONS)
        acts = {type(m).__name__ for m in self.network if not isinstance(m, nn.Linear)}
        state = {k: v.detach().cpu().clone() for k, v in self.network.state_dict().items()}
        return {
            "format": EXPORT_FORMAT,
            "kind": "benchmarl-shared-mlp-actor",
            "frame": self.frame,
            "layout": _layout_signature(self.layout),
            "layout_max_distance_to_goal_m": float(self.layout.max_distance_to_goal_m),
            "sizes": sizes,
            "activation": next(iter(acts)) if acts else "Tanh",
            "scale": self.scale.clone(),
            "state_dict": state,
            "digest": _digest(state, self.scale, self.frame),
            "metadata": self.metadata,
        }

    def save(self, path: str | Path) -> Path:
        """Write a weights-only file: ``torch.load(path, weights_only=True)`` reads it."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        buffer = io.BytesIO()
        torch.save(self.state(), buffer)
        path.write_bytes(buffer.getvalue())
        return path

    @classmethod
    def load(cls, path: str | Path, layout: ObservationLayout | None = None) -> BenchMARLPolicy:
        """Load an exported policy with ``torch.load(..., weights_only=True)``.

        Raises:
            FileNotFoundError: no such file.
            ExportError: not a weights-only export, corrupt, wrong format, weights whose
                digest does not match, or a layout other than ``layout``.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"exported policy not found: {path}")
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
        except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, AttributeError) as exc:
            raise ExportError(f"{path} is not a valid weights-only exported policy: {exc}") from exc
        if not isinstance(payload, dict) or payload.get("kind") != "benchmarl-shared-mlp-actor":
            raise ExportError(f"{path} is not a uas-sep-env BenchMARL policy export")
        if payload.get("format") not in READ_FORMATS:
            raise ExportError(f"{path} has format {payload.get('format')!r}; this package reads {READ_FORMATS}")
        state, scale = payload["state_dict"], payload["scale"]
        frame = payload.get("frame", "world") if payload["format"] >= 2 else "world"
        if frame not in FRAMES:
            raise ExportError(f"{path} has frame {frame!r}; expected one of {FRAMES}")
        if _digest(state, scale, frame) != payload["digest"]:
            raise ExportError(f"{path}: weights do not match their recorded SHA-256 digest (file modified)")
        sig = payload["layout"]
        if layout is not None and _layout_signature(layout) != sig:
            raise ExportError(f"{path} was trained on layout {sig}, the env's is {_layout_signature(layout)}")
        try:
            train_layout = ObservationLayout(num_intruders=int(sig["num_intruders"]),
                                             sensing_range_m=float(sig["sensing_range_m"]),
                                             max_distance_to_goal_m=float(payload["layout_max_distance_to_goal_m"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise ExportError(f"{path} has an invalid layout entry: {exc}") from exc
        network = build_mlp(payload["sizes"], str(payload["activation"]))
        try:
            network.load_state_dict(state)
        except RuntimeError as exc:
            raise ExportError(f"{path}: weights do not fit the network: {exc}") from exc
        return cls(network, scale, layout if layout is not None else train_layout, dict(payload["metadata"]),
                   frame=frame)


def shipped_policy_path() -> Path:
    """Path of the BenchMARL IPPO policy shipped in ``uas_sep_env/checkpoints``."""
    return Path(str(resources.files("uas_sep_env.checkpoints").joinpath(SHIPPED_POLICY)))


def load_shipped_policy(layout: ObservationLayout | None = None) -> BenchMARLPolicy:
    """The shipped BenchMARL IPPO policy (``docs/benchmarl.md`` gives its training run)."""
    return BenchMARLPolicy.load(shipped_policy_path(), layout=layout)

