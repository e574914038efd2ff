"""The one episode runner: fly a policy through a (transformed) batched env until every row's
episode has ended, counting decisions and action-filter reports once.

:func:`evaluate` and the sweep runner (:mod:`uas_sep_env.apps.experiments.runner`) both call
:func:`run_episodes`. Rows are never refilled: a finished row keeps stepping (its actions are
ignored by the metrics) until the last row ends, and its record is read from
:meth:`~uas_sep_env.simulator.core.BatchedAirspace.episode_stats` at the step its episode ended.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.utils import step_mdp

from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv
from uas_sep_env.keys import ACTIVE_KEY, report_key

from .records import EpisodeRecord

__all__ = ["run_episodes", "action_report_keys", "RunStats"]

Policy = Callable[[TensorDictBase], TensorDictBase]


@dataclass(frozen=True)
class RunStats:
    """What one :func:`run_episodes` call cost.

    Attributes:
        steps: Environment steps (the longest episode).
        agent_steps: Active-aircraft decisions over all rows.
    """

    steps: int
    agent_steps: int


def action_report_keys(env: EnvBase | Sequence[Any]) -> tuple[str, ...]:
    """The ``report_key`` of every action stage in ``env``'s transforms, or in a list of
    transforms (outermost last)."""
    from uas_sep_env.stages.base import ActionStage
    from uas_sep_env.stages.torchrl import StageTransform

    if isinstance(env, EnvBase):
        if not isinstance(env, TransformedEnv):
            return ()
        transforms = list(env.transform) if hasattr(env.transform, "__iter__") else [env.transform]
    else:
        transforms = list(env)
    return tuple(t.stage.report_key for t in transforms
                 if isinstance(t, StageTransform) and isinstance(t.stage, ActionStage))


def run_episodes(env: EnvBase, base: UASSepTorchEnv, policy: Policy, seeds: Sequence[int], *,
                 on_finished: Callable[[list[tuple[int, EpisodeRecord]]], None] | None = None,
                 every: Callable[[int], None] | None = None,
                 observe: Callable[[TensorDictBase, torch.Tensor], None] | None = None,
                 ) -> tuple[list[EpisodeRecord], RunStats]:
    """Fly one episode per row of ``base`` (row ``b`` seeded ``seeds[b]``) to its end.

    Args:
        env: ``base`` or a :class:`~torchrl.envs.TransformedEnv` of it (stages included).
        base: The :class:`UASSepTorchEnv` under ``env``.
        policy: Callable on a TensorDict writing ``("agents", "action")``.
        seeds: One traffic seed per row.
        on_finished: Receives ``[(row, record), ...]`` at every step where rows finished.
        every: Called with the step count after each step (progress, stop requests: it may
            raise to abort).
        observe: Called after each step with the step's TensorDict (root: what the policy
            saw and did; ``"next"``: the outcome) and the ``(B,)`` bool mask of rows still in
            their episode, while the simulator (``base.airspace``) holds the step's truth --
            for recorders (forensics, pictures).

    Returns:
        ``(records in row order, RunStats)``. A record's ``override_rate`` /
        ``infeasible_rate`` count decisions that *any* action stage overrode / found
        infeasible (NaN without an action stage).
    """
    b, n = base.batch_size[0], base.n_flights
    if len(seeds) != b:
        raise ValueError(f"seeds needs one seed per row ({b}), got {len(seeds)}")
    keys = action_report_keys(env)
    base.airspace.seed([int(s) for s in seeds])
    device = base.device
    finished = torch.zeros(b, dtype=torch.bool, device=device)
    truncated = torch.zeros(b, dtype=torch.bool, device=device)
    decisions = torch.zeros(b, dtype=torch.long, device=device)
    overrides = torch.zeros(b, dtype=torch.long, device=device)
    infeasible = torch.zeros(b, dtype=torch.long, device=device)
    records: list[EpisodeRecord | None] = [None] * b
    steps = 0
    td = env.reset()
    while not bool(finished.all()):
        active = td.get(ACTIVE_KEY).reshape(b, n)
        td = policy(td)
        td = env.step(td)
        steps += 1
        running = ~finished
        decisions += torch.where(running, active.sum(-1), 0)
        if keys:
            nxt = td.get("next")
            over = torch.zeros_like(active)
            infe = torch.zeros_like(active)
            for key in keys:
                over |= nxt.get(report_key(key, "overridden")).reshape(b, n)
                infe |= nxt.get(report_key(key, "infeasible")).reshape(b, n)
            overrides += torch.where(running, (over & active).sum(-1), 0)
            infeasible += torch.where(running, (infe & active).sum(-1), 0)
        if observe is not None:
            observe(td, running)
        done = td.get(("next", "done")).reshape(b)
        newly = done & running
        if bool(newly.any()):
            truncated |= newly & td.get(("next", "truncated")).reshape(b)
            finished |= newly
            ended = torch.nonzero(newly).flatten()
            stats = base.airspace.episode_stats(ended)
            batch = []
            for position, i in enumerate(ended.tolist()):
                record = EpisodeRecord.from_stats(
                    int(seeds[i]), {k: v[position].item() for k, v in stats.items()}, int(decisions[i]),
                    int(overrides[i]) if keys else None, int(infeasible[i]) if keys else None,
                    bool(truncated[i]))
                records[i] = record
                batch.append((i, record))
            if on_finished is not None:
                on_finished(batch)
        td = step_mdp(td, keep_other=True)
        if every is not None:
            every(steps)
    assert all(r is not None for r in records)
    return [r for r in records if r is not None], RunStats(steps, int(decisions.sum()))
