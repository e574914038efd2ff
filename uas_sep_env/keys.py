"""TensorDict keys of :class:`~uas_sep_env.adapters.envs.torchrl_env.UASSepTorchEnv` and of the stage
transforms: the one place their names are spelt.

Layout (VMAS/BenchMARL convention): ``observation_spec["agents"]`` minus ``("agents",
"info")`` holds only what a policy may read (the observation and the active mask). Truth,
per-aircraft episode flags and stage reports live under ``("agents", "info")``, episode
statistics under the root ``"info"`` group, the reward *and* the safety cost in the reward
spec.
"""

from __future__ import annotations

__all__ = [
    "AGENTS", "INFO", "AGENT_INFO", "OBSERVATION_KEY", "ACTIVE_KEY", "ACTION_KEY", "REWARD_KEY",
    "COST_KEY", "AGENT_DONE_KEY", "AGENT_TERMINATED_KEY", "NMAC_KEY", "INTRUDER_IDS_KEY",
    "NEAREST_SEPARATION_KEY", "EPISODE_INFO_KEYS", "EPISODE_END_KEYS", "report_key",
    "CBF_SLACK_KEY", "CBF_MIN_BARRIER_KEY", "NOMINAL_ACTION_KEY", "FILTERED_ACTION_KEY",
    "CBF_OVERRIDDEN_KEY", "CBF_INFEASIBLE_KEY",
]

AGENTS = "agents"
"""The per-aircraft group."""
INFO = "info"
"""The root group of episode statistics."""
AGENT_INFO = (AGENTS, INFO)
"""The per-aircraft group of everything a policy must not read."""

OBSERVATION_KEY = (AGENTS, "observation")
"""``(B, N, F)`` observation rows in physical units (see :mod:`uas_sep_env.layout`)."""
ACTIVE_KEY = (AGENTS, "active")
"""``(B, N, 1)`` bool: the aircraft is flying (the loss mask)."""
ACTION_KEY = (AGENTS, "action")
"""``(B, N)`` int64 codes 0, 1, 2 = decelerate, hold, accelerate."""
REWARD_KEY = (AGENTS, "reward")
"""``(B, N, 1)`` per-aircraft reward (in ``"next"``)."""
COST_KEY = (AGENTS, "cost")
"""``(B, N, 1)`` per-aircraft safety cost (in ``"next"``; :mod:`uas_sep_env.cost`)."""

AGENT_DONE_KEY = (*AGENT_INFO, "done")
"""``(B, N, 1)`` bool: the aircraft arrived or the episode ended (in ``"next"``). A
per-aircraft *observation* for value targets (GAE: ``done`` key of the loss), not an env
done key, so an arrival never resets the batch row."""
AGENT_TERMINATED_KEY = (*AGENT_INFO, "terminated")
"""``(B, N, 1)`` bool: the aircraft arrived or every flight did (GAE's ``terminated``)."""
NMAC_KEY = (*AGENT_INFO, "nmac")
"""``(B, N, 1)`` bool: an NMAC of this aircraft began this step (in ``"next"``)."""
INTRUDER_IDS_KEY = (*AGENT_INFO, "intruder_ids")
"""``(B, N, K)`` int64 flight slot in each intruder slot, -1 where empty."""
NEAREST_SEPARATION_KEY = (*AGENT_INFO, "nearest_separation_m")
"""``(B, N, 1)`` true distance (m) to the nearest other flying aircraft (``inf`` if none)."""

EPISODE_INFO_KEYS = ("nmac_count", "flights_completed", "time_s", "episode_cost")
"""Running per-row counters under the root ``"info"`` group, every step."""
EPISODE_END_KEYS = ("mean_min_separation_m", "completed_fraction", "mean_delay_s",
                    "mean_delay_fraction")
"""Episode metrics under ``"info"``, written at the step a row's episode ends (NaN at other
steps), so they survive a collector's auto-reset in that step's ``"next"``."""


def report_key(group: str, field: str) -> tuple[str, str, str, str]:
    """Key of a stage report field, e.g. ``("agents", "info", "cbf", "overridden")``."""
    return (*AGENT_INFO, group, field)


CBF_SLACK_KEY = report_key("cbf", "slack")
"""``(B, N, 3)`` worst DT-CBF slack per action code, at observation time."""
CBF_MIN_BARRIER_KEY = report_key("cbf", "min_barrier")
"""``(B, N, 1)`` lowest worst-case barrier (m^2), at observation time."""
NOMINAL_ACTION_KEY = report_key("cbf", "nominal_action")
"""``(B, N)`` the policy's codes before the CBF filter (decision time, in ``"next"``)."""
FILTERED_ACTION_KEY = report_key("cbf", "filtered_action")
"""``(B, N)`` the codes the CBF filter applied (decision time, in ``"next"``)."""
CBF_OVERRIDDEN_KEY = report_key("cbf", "overridden")
"""``(B, N, 1)`` bool: the filter changed the policy's action (decision time, in ``"next"``)."""
CBF_INFEASIBLE_KEY = report_key("cbf", "infeasible")
"""``(B, N, 1)`` bool: no action satisfied the DT-CBF condition (decision time, in ``"next"``)."""
