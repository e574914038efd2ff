"""BenchMARL integration: a task for :class:`~uas_sep_env.UASSepTorchEnv`, masked PPO
losses, episode metrics in BenchMARL's loggers, and exported policies usable without
BenchMARL.

BenchMARL 1.5 pins ``torchrl < 0.12``, so it lives in its own virtual environment
(``bash tools/benchmarl_venv.sh`` creates ``.venv-benchmarl``; see ``docs/benchmarl.md``).
This module imports in any environment: the pure parts below need only torch/torchrl; the
BenchMARL classes (:data:`BENCHMARL_NAMES`: :class:`UASSepTask`, :class:`UASSepClass`,
:class:`MaskedMappoConfig`, :class:`MaskedIppoConfig`, :class:`EpisodeMetricsCallback`,
:class:`WallClockBudget`, :class:`HoldBiasInit`, :func:`mappo_config`, :func:`ippo_config`,
:func:`experiment_config`, :func:`export_policy`, :class:`AttentionModelConfig` (the package's
attention network as a BenchMARL model), :func:`export_attention_policy`, ...) load on first use and raise an
:class:`ImportError` naming the recipe where BenchMARL is missing (there ``dir()`` does not list
them, so ``inspect.getmembers`` and other tools that walk ``dir()`` work).

What the task does with the env's keys (names in :mod:`uas_sep_env.keys`):

* the policy (and critic) read ``("agents", "observation")`` only -- never ``("agents",
  "info")``, ``("agents", "active")`` or the done copies below. ``observation_frame`` picks
  what that row is, *after* every stage (threat models and filters work in the world frame,
  in metres): ``"world"`` (default) divides the env's row by
  :meth:`~uas_sep_env.layout.ObservationLayout.scale` when ``normalize_observation``;
  ``"ownship"`` applies :class:`AgentObservation`, the per-aircraft SB3 recipe's own map
  (:func:`uas_sep_env.agent_observation.agent_rows`: intruders rotated into the own heading's
  frame, relative velocity, then the frozen
  :class:`~uas_sep_env.agent_observation.ObservationScale`);
* :class:`PerAircraftDone` copies the per-aircraft arrival flags ``("agents", "info",
  "done" | "terminated")`` to ``("agents", "done" | "terminated")`` as *observations* (not
  done-spec entries, so an arrival never resets the batch row): BenchMARL's PPO
  ``process_batch`` then feeds them to GAE instead of broadcasting the root done, and an
  arrival ends that aircraft's trajectory;
* :class:`MaskedMappoConfig` / :class:`MaskedIppoConfig` build a clipped PPO loss that
  averages every loss term over the active aircraft-steps (``("agents", "active")`` at the
  decision step), so inactive slots do not dilute the loss;
* episode statistics (root ``("next", "info")`` at the step a row's episode ends) reach
  BenchMARL's loggers: collection batches through :meth:`UASSepClass.log_info`
  (``collection/episode/...``), evaluation rollouts through
  :class:`EpisodeMetricsCallback` (``eval/episode/...``);
* :class:`FlattenAgentInfo` turns nested stage reports (``("agents", "info", "cbf",
  "slack")``) into flat entries (``"cbf_slack"``) that BenchMARL's logger can average, and
  re-nests them for the action filter on the way in;
* evaluation rollouts last ``max_steps`` = the scenario's time limit (1 s steps), so no
  episode is cut; BenchMARL's logger cuts each rollout at its first root done (the traffic
  is done), so nothing is padded;
* seeds: BenchMARL's experiment seed reaches the env (row ``b`` seeded ``seed + b``) and,
  through the env's per-episode keys, every stage's random draws.
"""

from __future__ import annotations

import importlib.util
from typing import Any

from uas_sep_env.adapters.benchmarl_env import (
    EPISODE_METRICS,
    EXPORT_FORMAT,
    AgentObservation,
    BenchMARLPolicy,
    ExportError,
    FlattenAgentInfo,
    PerAircraftDone,
    UASSepTaskConfig,
    base_env,
    build_mlp,
    cut_at_first_done,
    episode_records,
    load_shipped_policy,
    make_env,
    observation_scaling,
    observation_transform,
    shipped_policy_path,
    summarize_episodes,
)

__all__ = [
    "BENCHMARL_HINT", "BENCHMARL_NAMES", "UASSepTaskConfig", "PerAircraftDone", "FlattenAgentInfo", "AgentObservation",
    "observation_transform", "base_env",
    "make_env", "episode_records", "summarize_episodes", "EPISODE_METRICS", "BenchMARLPolicy", "ExportError",
    "EXPORT_FORMAT", "shipped_policy_path", "load_shipped_policy", "observation_scaling", "build_mlp",
    "cut_at_first_done",
]

BENCHMARL_HINT = (
    "BenchMARL is not importable in this environment. BenchMARL 1.5 needs torchrl < 0.12, so it "
    "lives in its own virtual environment: run `bash tools/benchmarl_venv.sh` from the repository "
    "root and use `.venv-benchmarl/bin/python` (see docs/benchmarl.md)."
)
"""The message of the :class:`ImportError` raised where BenchMARL is missing."""

BENCHMARL_NAMES = ("UASSepTask", "UASSepClass", "MaskedMappo", "MaskedMappoConfig", "MaskedIppo",
                   "MaskedIppoConfig", "MaskedClipPPOLoss", "EpisodeMetricsCallback", "WallClockBudget",
                   "BudgetReached", "final_checkpoint", "HoldBiasInit", "EvaluationHook", "mappo_config", "ippo_config",
                   "experiment_config", "export_policy", "AttentionModel", "AttentionModelConfig",
                   "export_attention_policy")
"""The names this module loads from BenchMARL on first use (not in ``__all__``: a star import
must work without BenchMARL)."""


def __getattr__(name: str) -> Any:
    if name in BENCHMARL_NAMES:
        if importlib.util.find_spec("benchmarl") is None:
            raise ImportError(f"uas_sep_env.adapters.benchmarl.{name} needs BenchMARL. {BENCHMARL_HINT}")
        try:
            from uas_sep_env.adapters import _benchmarl_attention, _benchmarl_task
        except ImportError as exc:
            raise ImportError(f"uas_sep_env.adapters.benchmarl.{name} needs BenchMARL: {BENCHMARL_HINT} "
                              f"(import failed with: {exc})") from exc
        return getattr(_benchmarl_attention if name in _benchmarl_attention.__all__ else _benchmarl_task, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    # The BenchMARL names are listed only where BenchMARL is importable: tools that walk dir()
    # (inspect.getmembers, pydoc, IDEs) expect every listed name to be gettable.
    present = importlib.util.find_spec("benchmarl") is not None
    return sorted({*globals(), *(BENCHMARL_NAMES if present else ())})
