"""TensorDict keys of :class:`~uas_sep_env.envs.torchrl_env.UASSepTorchEnv` and of the
filter transforms: the one place their names are spelt."""

from __future__ import annotations

__all__ = [
    "AGENTS", "OBSERVATION_KEY", "ACTIVE_KEY", "ACTION_KEY", "REWARD_KEY", "AGENT_DONE_KEY",
    "AGENT_TERMINATED_KEY", "NMAC_KEY", "CBF_SLACK_KEY", "CBF_MIN_BARRIER_KEY",
    "NOMINAL_ACTION_KEY", "FILTERED_ACTION_KEY", "CBF_OVERRIDDEN_KEY", "CBF_INFEASIBLE_KEY",
]

AGENTS = "agents"
"""The per-aircraft group."""

OBSERVATION_KEY = (AGENTS, "observation")
"""``(B, N, F)`` observation rows in physical units (see :mod:`uas_sep_env.layout`)."""
ACTIVE_KEY = (AGENTS, "active")
"""``(B, N, 1)`` bool: the aircraft is flying (the loss mask)."""
ACTION_KEY = (AGENTS, "action")
"""``(B, N)`` int64 codes 0, 1, 2 = decelerate, hold, accelerate."""
REWARD_KEY = (AGENTS, "reward")
"""``(B, N, 1)`` per-aircraft reward (in ``"next"``)."""
AGENT_DONE_KEY = (AGENTS, "done")
"""``(B, N, 1)`` bool: the aircraft arrived or the episode ended (in ``"next"``)."""
AGENT_TERMINATED_KEY = (AGENTS, "terminated")
"""``(B, N, 1)`` bool: the aircraft arrived or every flight did (in ``"next"``)."""
NMAC_KEY = (AGENTS, "nmac")
"""``(B, N, 1)`` bool: an NMAC of this aircraft began this step (in ``"next"``)."""

CBF_SLACK_KEY = (AGENTS, "cbf_slack")
"""``(B, N, 3)`` worst DT-CBF slack per action code, at observation time."""
CBF_MIN_BARRIER_KEY = (AGENTS, "cbf_min_barrier")
"""``(B, N, 1)`` lowest worst-case barrier (m^2), at observation time."""
NOMINAL_ACTION_KEY = (AGENTS, "nominal_action")
"""``(B, N)`` the policy's codes before the CBF filter (decision time, in ``"next"``)."""
FILTERED_ACTION_KEY = (AGENTS, "filtered_action")
"""``(B, N)`` the codes the CBF filter applied (decision time, in ``"next"``)."""
CBF_OVERRIDDEN_KEY = (AGENTS, "cbf_overridden")
"""``(B, N, 1)`` bool: the filter changed the policy's action (decision time, in ``"next"``)."""
CBF_INFEASIBLE_KEY = (AGENTS, "cbf_infeasible")
"""``(B, N, 1)`` bool: no action satisfied the DT-CBF condition (decision time, in ``"next"``)."""
