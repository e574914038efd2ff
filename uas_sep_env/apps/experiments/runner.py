"""Batched execution of a sweep: work units, chunks, and the per-chunk episode loop.

A *work unit* is one (configuration, episode) pair. Units are grouped into *chunks* of one
filter type; a chunk runs as one :class:`~uas_sep_env.adapters.envs.torchrl_env.UASSepTorchEnv`
with one batch row per unit, under the TorchRL transforms of :mod:`uas_sep_env.filters`
with **per-row** parameter tensors ``(B,)`` (``R`` for the degradation, ``R_max`` and
``alpha_s`` for the filter), so a chunk mixes any configurations of its filter. Row ``b``
is seeded with ``seed + episode_b``, so episode ``k`` flies the same traffic in every
configuration (paired seeds) whatever chunk it lands in; the random threat models draw from
that seed too (:mod:`uas_sep_env.rng`), so no record depends on how the work was split into
chunks or workers. The episodes are flown by the shared runner
:func:`uas_sep_env.apps.evaluation.runner.run_episodes`.

Rows whose episode has ended are not refilled: they keep stepping until the chunk's last
episode ends. That is cheap (a finished row has no flying aircraft: the compact core step
and the policy, which runs on flying aircraft only, skip it) and keeps each chunk one
fixed-shape batch. Chunks are ordered episode-major across all configurations, so a sweep
stopped early has about the same number of episodes in every configuration.

One record (a plain dict) per finished episode is handed to an ``emit`` callback at the
step it finishes: the configuration fields, ``episode``, the fields of
:class:`~uas_sep_env.apps.evaluation.EpisodeRecord`, and ``throughput_per_h``.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import torch
from torchrl.envs import Compose, TransformedEnv

from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv
from uas_sep_env.apps.evaluation.records import EpisodeRecord
from uas_sep_env.apps.evaluation.runner import run_episodes
from uas_sep_env.baselines import HoldSpeed, Policy, RandomPolicy, RuleBasedPolicy
from uas_sep_env.constants import CRUISE_SPEED_MPS
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.scenario import Scenario, default_scenario, load_scenario

from .spec import FILTERS, RunConfig, SweepDefinition

__all__ = [
    "WorkUnit",
    "Chunk",
    "ChunkResult",
    "plan_chunks",
    "run_chunk",
    "chunk_env",
    "build_policy",
    "policy_digest",
    "scenario_of",
    "scenario_digest",
    "record_key",
    "RECORD_CONFIG_FIELDS",
]

logger = logging.getLogger(__name__)

THREAT_OF_MODEL = {"deterministic": "adversarial", "probabilistic": "contamination", "uniform": "uniform"}
"""Sweep-file degradation models (names kept so existing results files still match) ->
threat-model stages."""

RECORD_CONFIG_FIELDS: tuple[str, ...] = ("config", "filter", "R", "R_max", "alpha_s", "gamma", "episode")
"""Leading fields of every record: the configuration key and fields, and the episode index."""

Emit = Callable[[list[dict[str, Any]]], None]
Progress = Callable[[float], None]


@dataclass(frozen=True)
class WorkUnit:
    """One episode of one configuration.

    Attributes:
        config: Index into :meth:`SweepDefinition.configurations`.
        episode: Episode index ``k`` (traffic seed ``definition.seed + k``).
    """

    config: int
    episode: int


@dataclass(frozen=True)
class Chunk:
    """Units of one filter type run side by side as one batched env.

    Attributes:
        index: Position in the plan (chunks are run and reported in this order).
        filter: The filter every unit's configuration uses.
        units: One batch row per unit.
    """

    index: int
    filter: str
    units: tuple[WorkUnit, ...]


@dataclass(frozen=True)
class ChunkResult:
    """What running a chunk cost.

    Attributes:
        index: The chunk's index.
        episodes: Episodes finished (the chunk's rows).
        steps: Environment steps taken (the longest episode's length).
        agent_steps: Flying-aircraft decisions (the sum of the records' ``decisions``).
        wall_s: Wall time of the episode loop (s), policy inference and filters included.
        setup_s: Time to build the env and transforms (s).
    """

    index: int
    episodes: int
    steps: int
    agent_steps: int
    wall_s: float
    setup_s: float


def record_key(record: dict[str, Any]) -> tuple[str, int]:
    """The identity of a record: ``(configuration key, episode)``."""
    return str(record["config"]), int(record["episode"])


def plan_chunks(definition: SweepDefinition, done: set[tuple[str, int]] | None = None,
                rows_per_chunk: int = 512, workers: int = 1) -> list[Chunk]:
    """Split the units not in ``done`` into chunks of at most ``rows_per_chunk`` rows.

    Per filter, pending units are taken episode-major (episode 0 of every configuration,
    then episode 1, ...) and cut into equal-sized chunks; chunks of the three filters are
    then interleaved by their first episode. With several ``workers`` the last chunk is cut
    into ``workers`` equal parts, so that the workers share the end of the run instead of
    one running the last chunk alone (no record depends on how units are grouped). The plan
    depends only on the definition, the done set, ``rows_per_chunk`` and ``workers``.

    Args:
        definition: The sweep.
        done: ``(config key, episode)`` pairs already recorded (skipped).
        rows_per_chunk: Batch rows per chunk (>= 1).
        workers: Processes the chunks will run on (>= 1).
    """
    if isinstance(rows_per_chunk, bool) or not isinstance(rows_per_chunk, int) or rows_per_chunk < 1:
        raise ValueError(f"rows_per_chunk must be an int >= 1, got {rows_per_chunk!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    done = done or set()
    configs = definition.configurations()
    pending: dict[str, list[WorkUnit]] = {f: [] for f in FILTERS}
    for episode in range(definition.episodes):
        for i, config in enumerate(configs):
            if (config.key, episode) not in done:
                pending[config.filter].append(WorkUnit(i, episode))
    drafts: list[tuple[int, int, str, tuple[WorkUnit, ...]]] = []
    for order, f in enumerate(FILTERS):
        units = pending[f]
        if not units:
            continue
        n = math.ceil(len(units) / rows_per_chunk)
        size = math.ceil(len(units) / n)
        for start in range(0, len(units), size):
            part = tuple(units[start:start + size])
            drafts.append((part[0].episode, order, f, part))
    drafts.sort(key=lambda d: (d[0], d[1]))
    if workers > 1 and drafts:
        first, order, f, last = drafts.pop()
        parts = min(workers, len(last))
        bounds = [len(last) * k // parts for k in range(parts + 1)]  # sizes differ by at most 1
        drafts.extend((first, order, f, last[a:b]) for a, b in itertools.pairwise(bounds))
    return [Chunk(i, f, part) for i, (_, _, f, part) in enumerate(drafts)]


# ---------------------------------------------------------------------- policy and scenario
def scenario_of(definition: SweepDefinition) -> Scenario:
    """The sweep's scenario (the default one when ``env.scenario`` is unset)."""
    path = definition.env.scenario
    return default_scenario() if path is None else load_scenario(path)


def scenario_digest(scenario: Scenario) -> str:
    """SHA-256 of the scenario's canonical JSON."""
    return hashlib.sha256(json.dumps(scenario.to_dict(), sort_keys=True).encode()).hexdigest()


def _layout(definition: SweepDefinition, scenario: Scenario) -> ObservationLayout:
    return ObservationLayout(num_intruders=definition.env.num_intruders,
                             sensing_range_m=definition.env.sensing_range_m,
                             max_distance_to_goal_m=float(scenario.max_route_length_m))


def _untrained_ppo(layout: ObservationLayout, seed: int) -> Policy:
    from uas_sep_env.baselines.ppo import PPOPolicy, make_networks

    # A private RNG state: the global generator is neither read nor left changed.
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        actor, critic = make_networks(layout)
    return PPOPolicy(actor, critic, deterministic=True, seed=seed)


def build_policy(definition: SweepDefinition, layout: ObservationLayout,
                 compile_policy: bool = False) -> Policy:
    """The policy of ``definition.policy`` for an env with ``layout``.

    ``"ppo"`` loads ``policy.checkpoint`` (default: the shipped checkpoint),
    ``"ppo_untrained"`` is a freshly initialised attention policy seeded with the sweep's
    seed (for development before a checkpoint exists). With ``compile_policy`` the PPO
    network is wrapped in ``torch.compile(dynamic=True)`` with weight freezing (same weights
    and math up to float rounding, ~1e-5 in the logits; about 1.2x faster than eager on CPU
    for the sparse attention network after a ~15 s warm-up; falls back to eager if
    compilation fails). ``policy.tanh = "fast"`` switches the PPO network's activations to
    :func:`~uas_sep_env.baselines.network.fast_tanh` first (:data:`~uas_sep_env.apps.experiments.spec.TANH_KINDS`).
    """
    spec = definition.policy
    policy: Policy
    if spec.kind == "ppo":
        from uas_sep_env.baselines.ppo import PPOPolicy, shipped_checkpoint_path

        path = spec.checkpoint or shipped_checkpoint_path()
        policy = PPOPolicy.load(path, layout=layout, deterministic=spec.deterministic,
                                seed=definition.seed)
    elif spec.kind == "ppo_untrained":
        policy = _untrained_ppo(layout, definition.seed)
    elif spec.kind == "hold":
        policy = HoldSpeed()
    elif spec.kind == "rule":
        policy = RuleBasedPolicy(layout)
    else:
        policy = RandomPolicy(seed=definition.seed)
    if spec.tanh == "fast":
        policy.network.use_fast_tanh(True)  # type: ignore[attr-defined]  # a PPO kind (validated)
    if compile_policy and isinstance(getattr(policy, "network", None), torch.nn.Module):
        try:
            # Freezing folds the (constant) weights and prepacks them for oneDNN (inference only).
            policy.network = torch.compile(policy.network, dynamic=True,  # type: ignore[attr-defined]
                                           options={"freezing": True})
        except Exception as exc:  # noqa: BLE001 - any backend failure: run eager instead
            logger.warning("torch.compile unavailable (%s); running the policy eagerly", exc)
    return policy


def policy_digest(definition: SweepDefinition, layout: ObservationLayout) -> str:
    """What identifies the policy's behaviour: a SHA-256 of the actor's weights for the PPO
    kinds (so a checkpoint re-saved with other metadata, or copied elsewhere, is the same
    policy and a retrained one is not), of the kind (and seed) otherwise."""
    spec = definition.policy
    h = hashlib.sha256(f"{spec.kind}:{spec.deterministic}".encode())
    if spec.kind in ("ppo", "ppo_untrained"):
        policy = build_policy(definition, layout)
        state = policy.network.state_dict()  # type: ignore[attr-defined]
        for key in sorted(state):
            h.update(key.encode())
            h.update(str(tuple(state[key].shape)).encode())
            h.update(state[key].detach().cpu().contiguous().numpy().tobytes())
    elif spec.kind == "random":
        h.update(str(definition.seed).encode())
    return h.hexdigest()


# ---------------------------------------------------------------------- one chunk
def _transforms(definition: SweepDefinition, configs: Sequence[RunConfig], filter_name: str,
                device: str | torch.device = "cpu") -> list[Any]:
    from uas_sep_env.bounds import GNSSBounds
    from uas_sep_env.stages.transforms import (
        CBFActionFilterTransform,
        GNSSDegradationTransform,
        ObservationFilterTransform,
    )

    d = definition.degradation
    bounds = GNSSBounds(kappa_pos_m=d.kappa_pos_m, kappa_speed_mps=d.kappa_speed_mps)
    r = torch.tensor([c.R for c in configs], dtype=torch.float32, device=device)
    params: dict[str, Any] = {"bounds": bounds}
    if d.model != "uniform":
        params.update(adversary=d.adversary, alpha_s=d.alpha_s)
    out: list[Any] = [GNSSDegradationTransform(r, model=THREAT_OF_MODEL[d.model], **params)]
    if filter_name == "none":
        return out
    r_max = torch.tensor([c.R_max for c in configs], dtype=torch.float32, device=device)
    alpha = torch.tensor([c.alpha_s for c in configs], dtype=torch.float32, device=device)
    if filter_name == "observation":
        out.append(ObservationFilterTransform(r_max, alpha_s=alpha, solver=definition.solver, bounds=bounds))
    elif filter_name in ("predictive", "predictive_nominal", "predictive_row", "observation+predictive"):
        from uas_sep_env.stages import PredictiveSafetyFilter, RightOfWayPredictiveFilter, StageTransform

        kind = RightOfWayPredictiveFilter if filter_name == "predictive_row" else PredictiveSafetyFilter
        extra = {"fallback": "nominal"} if filter_name == "predictive_nominal" else {}
        out.append(StageTransform(kind(r_max, alpha_s=alpha, solver=definition.solver, bounds=bounds, **extra)))
        if filter_name == "observation+predictive":   # the action filter innermost, as StageStack stacks them
            out.append(ObservationFilterTransform(r_max, alpha_s=alpha, solver=definition.solver, bounds=bounds))
    else:
        out.append(CBFActionFilterTransform(r_max, alpha_s=alpha, gamma=definition.gamma,
                                            solver=definition.solver, bounds=bounds))
    return out


def expected_steps(scenario: Scenario) -> int:
    """A rough episode length (s) for progress estimates: the spawn window plus the
    longest route at cruise speed, plus 10 %."""
    return int(1.1 * (scenario.spawn_window_s + scenario.max_route_length_m / CRUISE_SPEED_MPS))


def _record(episode: EpisodeRecord, unit: WorkUnit, config: RunConfig) -> dict[str, Any]:
    """A results-file record: the configuration key and fields, the episode, its outcome."""
    record: dict[str, Any] = {"config": config.key, **config.to_dict(), "episode": unit.episode}
    record.update(asdict(episode))
    completed, time_s = episode.flights_completed, episode.time_s
    record["throughput_per_h"] = 3600.0 * completed / time_s if time_s > 0 else math.nan
    return record


def chunk_env(chunk: Chunk, definition: SweepDefinition, scenario: Scenario | None = None,
              device: str | torch.device = "cpu", kernel: str = "auto",
              ) -> tuple[TransformedEnv, UASSepTorchEnv, list[RunConfig]]:
    """The batched env a chunk runs in: ``(env under the chunk's transforms, base env, one
    configuration per row)``, on ``device`` with the simulator ``kernel`` (as for
    :class:`UASSepTorchEnv`; the records do not depend on it beyond float rounding).

    Raises:
        ValueError: the chunk mixes filters.
    """
    configs_all = definition.configurations()
    configs = [configs_all[u.config] for u in chunk.units]
    if any(c.filter != chunk.filter for c in configs):
        raise ValueError(f"chunk {chunk.index} mixes filters; every unit must use {chunk.filter!r}")
    scenario = scenario if scenario is not None else scenario_of(definition)
    base = UASSepTorchEnv(num_envs=len(chunk.units), scenario=scenario,
                          sensing_range_m=definition.env.sensing_range_m,
                          num_intruders=definition.env.num_intruders, validate_actions=False, device=device,
                          kernel=kernel)
    return TransformedEnv(base, Compose(*_transforms(definition, configs, chunk.filter, device))), base, configs


def run_chunk(chunk: Chunk, definition: SweepDefinition, policy: Policy, emit: Emit,
              progress: Progress | None = None, should_stop: Callable[[], bool] | None = None,
              scenario: Scenario | None = None, device: str | torch.device = "cpu",
              kernel: str = "auto") -> ChunkResult:
    """Run every unit of ``chunk`` to the end of its episode; ``emit`` the records of the
    rows that finish at each step (in row order).

    Args:
        chunk: The units (one batch row each).
        definition: The sweep they belong to.
        policy: Any :class:`~uas_sep_env.baselines.Policy` (called on the TensorDict).
        emit: Receives a list of records each step where rows finished.
        progress: Receives the chunk's estimated completed fraction now and then.
        should_stop: Polled every 64 steps; ``True`` aborts the chunk (``RuntimeError``).
        scenario: The sweep's scenario (loaded from the definition when omitted).
        device, kernel: Where the chunk's env runs and its simulator kernel (see
            :func:`chunk_env`; the policy must accept observations on ``device``).

    Returns:
        :class:`ChunkResult` (timings and agent-steps).
    """
    start = time.perf_counter()
    scenario = scenario if scenario is not None else scenario_of(definition)
    env, base, configs = chunk_env(chunk, definition, scenario, device, kernel)
    seeds = [definition.seed + u.episode for u in chunk.units]
    if hasattr(policy, "reset"):
        policy.reset(seeds[0])
    setup_s = time.perf_counter() - start
    expect = max(expected_steps(scenario), 1)

    def finished(batch: list[tuple[int, EpisodeRecord]]) -> None:
        emit([_record(record, chunk.units[i], configs[i]) for i, record in batch])

    def every(steps: int) -> None:
        if steps % 64 == 0:
            if progress is not None:
                progress(min(steps / expect, 0.99))
            if should_stop is not None and should_stop():
                raise RuntimeError(f"chunk {chunk.index} stopped at step {steps}")

    loop_start = time.perf_counter()
    with torch.inference_mode():
        _, stats = run_episodes(env, base, policy, seeds, on_finished=finished, every=every)
    if progress is not None:
        progress(1.0)
    wall = time.perf_counter() - loop_start
    return ChunkResult(chunk.index, len(chunk.units), stats.steps, stats.agent_steps, wall, setup_s)
