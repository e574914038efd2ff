"""The PPO learner: actor/critic modules, the clipped loss, and one update over a rollout.

Roles as in TorchRL's ``sota-implementations/ppo`` utilities: :func:`make_models` builds the
modules, the loss (with its GAE estimator) and the optimiser once; :func:`update` takes one
collected batch ``(B, T)`` (per-aircraft entries ``(B, T, N)``) through

1. :func:`advantages` -- GAE over the per-aircraft ``done``/``terminated`` flags (and, for
   PPO-Lagrangian, the multiplier step and the cost GAE), under ``torch.no_grad``;
2. :func:`flatten_active` -- the active aircraft-steps as one flat sample batch (inactive
   slots never enter the loss), advantages normalised or penalised;
3. :func:`optimise` -- ``epochs`` passes of shuffled minibatches of ``minibatch_size``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch.distributions import Categorical
from torchrl.modules import ProbabilisticActor
from torchrl.objectives import ClipPPOLoss, ValueEstimators
from torchrl.objectives.value import GAE

from uas_sep_env.apps.training.config import TrainConfig
from uas_sep_env.apps.training.lagrangian import (
    COST_ADVANTAGE,
    COST_TARGET,
    COST_VALUE,
    LagrangeMultiplier,
    cost_estimator,
    penalized_advantage,
)
from uas_sep_env.baselines.network import ActiveRows, AttentionNetwork
from uas_sep_env.baselines.ppo import make_networks
from uas_sep_env.keys import (
    ACTION_KEY,
    ACTIVE_KEY,
    AGENT_DONE_KEY,
    AGENT_TERMINATED_KEY,
    AGENTS,
    INFO,
    OBSERVATION_KEY,
    REWARD_KEY,
)
from uas_sep_env.layout import ObservationLayout

__all__ = ["Models", "Lagrangian", "make_models", "make_lagrangian", "update", "advantages",
           "state_values", "flatten_active", "optimise", "set_learning_rate"]

LOGITS = (AGENTS, "logits")
LOG_PROB = (AGENTS, "action_log_prob")
VALUE = (AGENTS, "state_value")
ADVANTAGE = (AGENTS, "advantage")
TARGET = (AGENTS, "value_target")

_LOSS_TERMS = ("loss_objective", "loss_critic", "loss_entropy", "entropy")


@dataclass
class Lagrangian:
    """PPO-Lagrangian state of a run: the multiplier, the cost critic and its GAE."""

    multiplier: LagrangeMultiplier
    critic_net: AttentionNetwork
    critic: TensorDictModule
    estimator: Any


@dataclass
class Models:
    """What the learner trains: the networks, their TorchRL modules, the loss and Adam.

    Attributes:
        actor_net, critic_net: The attention networks (on ``config.device``).
        actor: The stochastic policy module the collector runs.
        loss: :class:`ClipPPOLoss` with its GAE estimator.
        optimiser: Adam over every trained parameter (loss and cost critic).
        lagrangian: PPO-Lagrangian state, or ``None`` for plain PPO.
    """

    actor_net: AttentionNetwork
    critic_net: AttentionNetwork
    actor: ProbabilisticActor
    loss: ClipPPOLoss
    optimiser: torch.optim.Optimizer
    lagrangian: Lagrangian | None
    gae: GAE

    def parameters(self) -> list[torch.nn.Parameter]:
        """Every trained parameter (clipped together)."""
        extra = list(self.lagrangian.critic.parameters()) if self.lagrangian is not None else []
        return list(self.loss.parameters()) + extra


def _active_module(net: AttentionNetwork, out_key: Any) -> TensorDictModule:
    # Values and logits are only needed at active rows: bootstrapping never reads an inactive
    # next state (an aircraft's last transition is its arrival, which is terminal).
    return TensorDictModule(ActiveRows(net), in_keys=[OBSERVATION_KEY, ACTIVE_KEY], out_keys=[out_key])


class _FlatRows(torch.nn.Module):
    """A network on rows that are all active (the learner's flattened samples): no mask
    gather and scatter, forward or backward. Same outputs as :class:`ActiveRows` there."""

    def __init__(self, network: AttentionNetwork) -> None:
        super().__init__()
        self.network = network

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.network(observation)


def _stochastic_policy(logits: TensorDictModule) -> ProbabilisticActor:
    return ProbabilisticActor(logits, in_keys={"logits": LOGITS}, out_keys=[ACTION_KEY],
                              distribution_class=Categorical, return_log_prob=True, log_prob_key=LOG_PROB)


def make_models(config: TrainConfig, actor_net: AttentionNetwork, critic_net: AttentionNetwork,
                lagrange_multiplier: float | None = None,
                trainer_state: dict[str, Any] | None = None) -> Models:
    """The actor module, the clipped PPO loss with GAE, the optional PPO-Lagrangian parts and
    Adam, everything on ``config.device``; ``trainer_state`` (a resumed run's) restores the
    optimiser and the cost critic, ``lagrange_multiplier`` the multiplier."""
    device = torch.device(config.device)
    actor_net, critic_net = actor_net.to(device), critic_net.to(device)
    actor_net.use_fast_tanh(config.fast_tanh)
    critic_net.use_fast_tanh(config.fast_tanh)
    actor = _stochastic_policy(_active_module(actor_net, LOGITS))  # what the collector runs
    # The loss sees only flattened active samples: the same networks without the mask.
    flat_actor = _stochastic_policy(TensorDictModule(_FlatRows(actor_net), in_keys=[OBSERVATION_KEY],
                                                     out_keys=[LOGITS]))
    flat_critic = TensorDictModule(_FlatRows(critic_net), in_keys=[OBSERVATION_KEY], out_keys=[VALUE])
    loss = ClipPPOLoss(flat_actor, flat_critic, clip_epsilon=config.clip_epsilon,
                       entropy_coeff=config.entropy_coef, critic_coeff=config.critic_coef,
                       loss_critic_type="smooth_l1", normalize_advantage=False)
    loss.set_keys(reward=REWARD_KEY, action=ACTION_KEY, sample_log_prob=LOG_PROB, value=VALUE,
                  done=AGENT_DONE_KEY, terminated=AGENT_TERMINATED_KEY, advantage=ADVANTAGE,
                  value_target=TARGET)
    loss.make_value_estimator(ValueEstimators.GAE, gamma=config.gamma, lmbda=config.gae_lambda,
                              deactivate_vmap=True)
    # GAE over values the learner computes itself (see state_values): no value network here.
    gae = GAE(gamma=config.gamma, lmbda=config.gae_lambda, value_network=None, deactivate_vmap=True)
    gae.set_keys(reward=REWARD_KEY, value=VALUE, done=AGENT_DONE_KEY, terminated=AGENT_TERMINATED_KEY,
                 advantage=ADVANTAGE, value_target=TARGET)
    lagrangian = make_lagrangian(config, actor_net.layout, lagrange_multiplier, trainer_state)
    trained = list(loss.parameters()) + (list(lagrangian.critic.parameters()) if lagrangian else [])
    optimiser = torch.optim.Adam(trained, lr=config.learning_rate)
    if trainer_state is not None:
        optimiser.load_state_dict(trainer_state["optimiser"])
    return Models(actor_net, critic_net, actor, loss, optimiser, lagrangian, gae)


def make_lagrangian(config: TrainConfig, layout: ObservationLayout, multiplier_value: float | None,
                    trainer_state: dict[str, Any] | None) -> Lagrangian | None:
    """The multiplier and a fresh (or resumed) cost critic when ``config.cost_limit`` is set."""
    if config.cost_limit is None:
        return None
    _, critic_net = make_networks(layout, config.embed_dim, config.num_heads)
    if trainer_state is not None and "cost_critic" in trainer_state:
        critic_net.load_state_dict(trainer_state["cost_critic"])
    critic_net = critic_net.to(torch.device(config.device)).train().use_fast_tanh(config.fast_tanh)
    multiplier = LagrangeMultiplier(config.cost_limit, config.lagrangian_multiplier_init,
                                    config.lagrangian_lr, config.lagrangian_upper_bound)
    if multiplier_value is not None:
        multiplier.load_state_dict({"value": multiplier_value})
    critic = _active_module(critic_net, COST_VALUE)
    return Lagrangian(multiplier, critic_net, critic, cost_estimator(critic, config.gamma, config.gae_lambda))


# ---------------------------------------------------------------------- one update
def advantages(models: Models, data: TensorDict) -> dict[str, float]:
    """GAE over ``(B, T, N)`` written into ``data`` (value targets and advantages); with
    PPO-Lagrangian first the multiplier step from the mean cost of the episodes that ended
    in ``data`` (kept when none did), then the cost GAE. Returns the Lagrangian's stats."""
    stats: dict[str, float] = {}
    lagrangian = models.lagrangian
    with torch.no_grad():
        value, next_value = state_values(models.critic_net, data)
        data.set(VALUE, value)
        data.set(("next", *VALUE), next_value)
        models.gae(data)
        if lagrangian is not None:
            ended = data.get(("next", "done")).squeeze(-1)
            episode_cost = (float(data.get(("next", INFO, "episode_cost"))[ended].float().mean())
                            if bool(ended.any()) else None)
            stats["train_episode_cost"] = math.nan if episode_cost is None else episode_cost
            stats["lagrange_multiplier"] = lagrangian.multiplier.update(episode_cost)
            lagrangian.estimator(data)
    return stats


def state_values(critic_net: AttentionNetwork, data: TensorDict) -> tuple[torch.Tensor, torch.Tensor]:
    """``(value, next value)``, each ``(B, T, N, 1)``, of a collected batch in one critic pass
    over its active aircraft-steps.

    The next state of step ``t`` is the state of step ``t + 1`` (the collector moves
    ``"next"`` to the root), except after the last step and where the row was reset; only
    those next states are evaluated separately. TorchRL's estimator would instead run the
    critic over the stacked root and next states, twice the work and a copy of both.
    """
    net = ActiveRows(critic_net)
    value = net(data.get(OBSERVATION_KEY), data.get(ACTIVE_KEY))
    nxt = data.get("next")
    next_value = torch.empty_like(value)
    next_value[:, :-1] = value[:, 1:]
    need = torch.zeros(value.shape[:2], dtype=torch.bool, device=value.device)
    need[:, -1] = True
    need[:, :-1] = nxt.get("done").reshape(need.shape)[:, :-1]
    rows = need.nonzero(as_tuple=True)
    next_value[rows] = net(nxt.get(OBSERVATION_KEY)[rows], nxt.get(ACTIVE_KEY)[rows])
    return value, next_value


def flatten_active(models: Models, data: TensorDict) -> tuple[TensorDict, torch.Tensor]:
    """``(samples, rewards)``: the active aircraft-steps of ``data`` as one flat batch
    ``(M,)`` holding only what the loss reads (advantages normalised, or penalised under
    PPO-Lagrangian), and their ``(M,)`` rewards."""
    agents = data.get(AGENTS)
    mask = agents.get("active").squeeze(-1)
    keys = ["observation", "active", "action", "action_log_prob", "advantage", "value_target", "state_value"]
    if models.lagrangian is not None:
        keys += [COST_ADVANTAGE[1], COST_TARGET[1]]
    flat = agents.select(*keys)[mask]
    adv = flat.get("advantage")
    if models.lagrangian is None:
        flat.set("advantage", (adv - adv.mean()) / (adv.std() + 1e-8))
    else:
        flat.set("advantage", penalized_advantage(adv, flat.get(COST_ADVANTAGE[1]),
                                                  models.lagrangian.multiplier.value))
    reward = data.get(("next", *REWARD_KEY)).squeeze(-1)[mask]
    return TensorDict({AGENTS: flat}, batch_size=flat.batch_size, device=flat.device), reward


def optimise(config: TrainConfig, models: Models, samples: TensorDict) -> dict[str, float]:
    """``config.epochs`` passes over ``samples`` in shuffled minibatches; mean loss terms.

    The loss terms are summed on the device and read once at the end (one host sync per
    update, not one per minibatch and term)."""
    m, lagrangian = samples.batch_size[0], models.lagrangian
    terms = _LOSS_TERMS + (("loss_cost_critic",) if lagrangian is not None else ())
    sums = torch.zeros(len(terms), dtype=torch.float64, device=samples.device)
    params = models.parameters()
    steps = 0
    for _ in range(config.epochs):
        order = torch.randperm(m).to(samples.device)
        for i in range(0, m, config.minibatch_size):
            batch = samples[order[i: i + config.minibatch_size]]
            values = models.loss(batch)
            total = values["loss_objective"] + values["loss_critic"] + values["loss_entropy"]
            if lagrangian is not None:
                predicted = lagrangian.critic(batch.select(OBSERVATION_KEY, ACTIVE_KEY)).get(COST_VALUE)
                cost_loss = config.critic_coef * torch.nn.functional.smooth_l1_loss(
                    predicted, batch.get((AGENTS, COST_TARGET[1])))
                total = total + cost_loss
                values = values.set("loss_cost_critic", cost_loss.detach())
            models.optimiser.zero_grad()
            total.backward()
            torch.nn.utils.clip_grad_norm_(params, config.max_grad_norm)
            models.optimiser.step()
            sums += torch.stack([values[k].detach().reshape(()).double() if k in values.keys()
                                 else sums.new_zeros(()) for k in terms])
            steps += 1
    return dict(zip(terms, (sums / max(steps, 1)).tolist(), strict=True))


def set_learning_rate(models: Models, learning_rate: float) -> None:
    """Set Adam's step size for the next update (every parameter group)."""
    for group in models.optimiser.param_groups:
        group["lr"] = learning_rate


def set_clip_epsilon(models: Models, clip_epsilon: float) -> None:
    """Set PPO's clip for the next update (``ClipPPOLoss``'s schedulable buffer, in place)."""
    models.loss.clip_epsilon.fill_(clip_epsilon)


def update(config: TrainConfig, models: Models, data: TensorDict) -> dict[str, float]:
    """One PPO update on a collected batch: :func:`advantages`, :func:`flatten_active`,
    :func:`optimise`. Returns the ``metrics.csv`` fields it measured (aircraft-steps, mean
    reward per aircraft-step, mean loss terms, the Lagrangian's)."""
    stats = advantages(models, data)
    samples, reward = flatten_active(models, data)
    m = samples.batch_size[0]
    stats.update({"aircraft_steps": m, "reward_per_aircraft_step": float(reward.mean()) if m else 0.0})
    stats.update(optimise(config, models, samples))
    return stats
