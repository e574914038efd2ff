"""TorchRL multi-agent PPO (MAPPO / IPPO) on the batched env, done right for this env.

The recipe of TorchRL's multi-agent PPO tutorial (``MultiAgentMLP``, ``ClipPPOLoss``, GAE over
the ``("agents", ...)`` group) with the three things this env needs:

1. **Per-aircraft done flags for GAE.** An aircraft's trajectory ends when it *arrives*,
   which does not end the episode. The env writes that flag as
   ``("agents", "info", "done" | "terminated")``; give those keys to the loss. (The
   tutorial's step that copies the root ``done`` into ``("agents", "done")`` would overwrite
   them and bootstrap every arrived aircraft's value from an empty slot.)
2. **The loss mask.** Only 6-48 % of the 65 slots fly in early batches; the inactive slots'
   zero rows must not dilute the loss: ``loss.loss_mask_key = ("agents", "active")``.
3. **Inputs of order one.** Observations are in physical units up to ~12 km; the outermost
   ``ScaleObservationTransform`` divides them by the layout's scale.

``--critic centralised`` (MAPPO) gives the critic every slot's observation; ``local`` (IPPO)
one aircraft's. Parameters are shared across aircraft (one network for all, as the package's
PPO). Run::

    python examples/torchrl_mappo.py --smoke           # 2 iterations on a small scenario (CI)
    python examples/torchrl_mappo.py --minutes 30      # then evaluated on seeded episodes
"""

from __future__ import annotations

import argparse
import time

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torch.distributions import Categorical
from torchrl.collectors import Collector
from torchrl.envs import Compose, TransformedEnv
from torchrl.modules import MultiAgentMLP, ProbabilisticActor
from torchrl.objectives import ClipPPOLoss, ValueEstimators

from uas_sep_env import UASSepTorchEnv
from uas_sep_env.adapters.scaling import ScaleObservationTransform
from uas_sep_env.filters import GNSSDegradationTransform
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
from uas_sep_env.reward import SeparationReward
from uas_sep_env.scenario import Route, Scenario

LOGITS, LOG_PROB, VALUE = (AGENTS, "logits"), (AGENTS, "action_log_prob"), (AGENTS, "state_value")

SMOKE = Scenario(name="smoke", routes=(Route("we", ((-800.0, 0.0), (800.0, 0.0)), 3),
                                       Route("sn", ((0.0, -800.0), (0.0, 800.0)), 3)),
                 spawn_window_s=60.0, min_spawn_spacing_m=150.0, time_limit_s=300)


def make_env(num_envs: int, seed: int, scenario: Scenario | None, R: float) -> TransformedEnv:
    """The batched env (a training reward with the NMAC-entry penalty), optional threat,
    scaled observations outermost."""
    base = UASSepTorchEnv(num_envs=num_envs, scenario=scenario, seed=seed, validate_actions=False,
                          reward_fn=SeparationReward(nmac_entry_penalty=30.0, slow_flight_weight=0.03,
                                                     fast_flight_weight=0.015))
    transforms = [GNSSDegradationTransform(R, model="contamination")] if R > 0 else []
    # 3. one fixed scale (the base layout's), the same in training and evaluation
    return TransformedEnv(base, Compose(*transforms, ScaleObservationTransform(base.layout)))


def make_modules(env: TransformedEnv, centralised_critic: bool) -> tuple[ProbabilisticActor, TensorDictModule]:
    n, f = env.observation_spec[OBSERVATION_KEY].shape[-2:]
    policy_net = MultiAgentMLP(n_agent_inputs=f, n_agent_outputs=3, n_agents=n, centralised=False,
                               share_params=True, depth=2, num_cells=128, activation_class=nn.Tanh)
    actor = ProbabilisticActor(
        TensorDictModule(policy_net, in_keys=[OBSERVATION_KEY], out_keys=[LOGITS]),
        in_keys={"logits": LOGITS}, out_keys=[ACTION_KEY], distribution_class=Categorical,
        return_log_prob=True, log_prob_key=LOG_PROB)
    critic_net = MultiAgentMLP(n_agent_inputs=f, n_agent_outputs=1, n_agents=n, centralised=centralised_critic,
                               share_params=True, depth=2, num_cells=128, activation_class=nn.Tanh)
    critic = TensorDictModule(critic_net, in_keys=[OBSERVATION_KEY], out_keys=[VALUE])
    return actor, critic


def make_loss(actor: ProbabilisticActor, critic: TensorDictModule) -> ClipPPOLoss:
    loss = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_coeff=0.001, normalize_advantage=False)
    loss.set_keys(reward=REWARD_KEY, action=ACTION_KEY, sample_log_prob=LOG_PROB, value=VALUE,
                  done=AGENT_DONE_KEY, terminated=AGENT_TERMINATED_KEY)  # 1. per-aircraft flags
    loss.loss_mask_key = ACTIVE_KEY                                          # 2. flying aircraft only
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
    return loss


def train(args: argparse.Namespace) -> tuple[ProbabilisticActor, int, float]:
    torch.manual_seed(args.seed)
    env = make_env(args.num_envs, args.seed, SMOKE if args.smoke else None, args.R)
    actor, critic = make_modules(env, args.critic == "centralised")
    loss = make_loss(actor, critic)
    optimiser = torch.optim.Adam(loss.parameters(), lr=3e-4)
    frames_per_batch = args.num_envs * args.rollout_steps
    collector = Collector(env, actor, frames_per_batch=frames_per_batch, total_frames=-1)
    start, iterations = time.monotonic(), 0
    for batch in collector:
        iterations += 1
        with torch.no_grad():
            loss.value_estimator(batch, params=loss.critic_network_params,
                                 target_params=loss.target_critic_network_params)
        for _ in range(args.epochs):
            values = loss(batch)
            total = values["loss_objective"] + values["loss_critic"] + values["loss_entropy"]
            optimiser.zero_grad()
            total.backward()
            torch.nn.utils.clip_grad_norm_(loss.parameters(), 1.0)
            optimiser.step()
        ended = batch["next", "done"].squeeze(-1)
        nmac = batch["next", INFO, "nmac_count"][ended].float().mean().item() if ended.any() else float("nan")
        active = batch[ACTIVE_KEY].float().mean().item()
        print(f"iteration {iterations:4d}: reward/aircraft-step "
              f"{batch[('next', *REWARD_KEY)][batch[ACTIVE_KEY]].mean().item():+.4f}, "
              f"active slots {100 * active:4.1f} %, NMAC/episode of ended episodes {nmac:.2f}")
        if (args.smoke and iterations >= 2) or (not args.smoke and time.monotonic() - start > 60 * args.minutes):
            break
    collector.shutdown()
    return actor, iterations, time.monotonic() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true", help="2 iterations on a small scenario")
    parser.add_argument("--minutes", type=float, default=30.0, help="wall-clock training budget")
    parser.add_argument("--critic", choices=("centralised", "local"), default="centralised",
                        help="centralised = MAPPO, local = IPPO")
    parser.add_argument("--num-envs", type=int, default=32)
    parser.add_argument("--rollout-steps", type=int, default=32)
    parser.add_argument("--epochs", type=int, default=4)
    parser.add_argument("--R", type=float, default=0.0, help="R-contamination while training")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=20, help="evaluation episodes")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.smoke:
        args.num_envs, args.rollout_steps, args.epochs = 4, 16, 1
    actor, iterations, wall = train(args)
    print(f"{iterations} iterations in {wall:.0f} s")
    if args.smoke:
        return
    from uas_sep_env.adapters.scaling import scale_observation
    from uas_sep_env.apps.evaluation import evaluate

    layout = UASSepTorchEnv(num_envs=1).layout  # the training scale (default scenario)

    def policy(td):  # type: ignore[no-untyped-def]
        scaled = td.clone(False).set(OBSERVATION_KEY, scale_observation(td.get(OBSERVATION_KEY), layout))
        return td.set(ACTION_KEY, actor(scaled).get(ACTION_KEY))

    print(evaluate(policy, episodes=args.episodes, seed=0, name=f"torchrl-{args.critic}").format_summary())


if __name__ == "__main__":
    main()
