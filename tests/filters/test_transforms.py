"""TorchRL transforms: specs, per-row parameters, seeding, CBF keys and rates, and equality
with the Gymnasium wrappers on identical inputs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from torchrl.envs import Compose, Transform, TransformedEnv
from torchrl.envs.utils import check_env_specs
from uas_sep_env.wrappers import CBFActionFilter, GNSSDegradation, ObservationFilter

import uas_sep_env  # noqa: F401
from uas_sep_env import UASSepTorchEnv
from uas_sep_env.filters import (
    CBFActionFilterTransform,
    GNSSDegradationTransform,
    ObservationFilterTransform,
    cbf_rates,
)
from uas_sep_env.scenario import Route, Scenario

CROSSING = Scenario(
    name="crossing",
    routes=(Route("we", ((-1000.0, 0.0), (1000.0, 0.0)), 3),
            Route("sn", ((0.0, -1000.0), (0.0, 1000.0)), 3)),
    spawn_window_s=60.0, min_spawn_spacing_m=150.0, time_limit_s=300,
)
OBS, ACTIVE, ACTION = ("agents", "observation"), ("agents", "active"), ("agents", "action")


def accelerate(td):
    """A deterministic policy (``rollout`` without one draws from the global RNG)."""
    n = td[OBS].shape[-2]
    td[ACTION] = torch.full((*td.batch_size, n), 2, dtype=torch.long)
    return td


def torch_env(transform, num_envs: int = 2, seed: int = 0) -> TransformedEnv:
    return TransformedEnv(UASSepTorchEnv(num_envs=num_envs, scenario=CROSSING, seed=seed), transform)


TRANSFORMS = {
    "degradation": lambda: GNSSDegradationTransform(R=0.5),
    "degradation_uniform_per_row": lambda: GNSSDegradationTransform(
        R=torch.tensor([0.0, 0.7]), model="uniform", seed=3),
    "degradation_contamination": lambda: GNSSDegradationTransform(R=0.5, model="contamination", seed=1),
    "observation_filter": lambda: ObservationFilterTransform(R_max=0.5),
    "observation_filter_exact_per_row": lambda: ObservationFilterTransform(
        R_max=torch.tensor([0.2, 1.0]), alpha_s=torch.tensor([5.0, 10.0]), solver="exact"),
    "cbf": lambda: CBFActionFilterTransform(R_max=0.5),
    "cbf_per_row": lambda: CBFActionFilterTransform(R_max=torch.tensor([0.0, 1.0]),
                                                    gamma=torch.tensor([0.1, 0.5])),
    "stack": lambda: Compose(GNSSDegradationTransform(R=0.5, model="uniform", seed=2),
                             CBFActionFilterTransform(R_max=0.5), ObservationFilterTransform(R_max=0.5)),
}


@pytest.mark.parametrize("name", sorted(TRANSFORMS))
def test_check_env_specs_and_bounds(name: str) -> None:
    env = torch_env(TRANSFORMS[name]())
    check_env_specs(env, seed=0)
    rollout = env.rollout(60, break_when_any_done=False)
    spec = env.observation_spec[OBS]
    low, high = spec.space.low.unsqueeze(1), spec.space.high.unsqueeze(1)  # (B, 1, N, F)
    for x in (rollout[OBS], rollout[("next", *OBS)]):
        assert ((x >= low) & (x <= high)).all(), "observations outside the declared bounds"
    active = rollout[ACTIVE].squeeze(-1)
    assert (rollout[OBS][~active] == 0).all()


def test_per_row_R_runs_different_configurations() -> None:
    bare = UASSepTorchEnv(num_envs=2, scenario=CROSSING, seed=4)
    env = torch_env(GNSSDegradationTransform(R=torch.tensor([0.0, 0.5])), seed=4)
    td0, td1 = bare.reset(), env.reset()
    for _ in range(40):
        for td in (td0, td1):
            td[ACTION] = torch.full((2, bare.n_flights), 2, dtype=torch.long)
        td0, td1 = bare.step(td0)["next"], env.step(td1)["next"]
    assert torch.equal(td0[OBS][0], td1[OBS][0])                  # R = 0: the truth
    assert not torch.equal(td0[OBS][1], td1[OBS][1])
    assert torch.equal(bare.airspace.position_m, env.base_env.airspace.position_m)  # same traffic


def test_random_streams_follow_the_env_seed() -> None:
    def first_observations(env_seed: int, stage_seed: int | None = None) -> torch.Tensor:
        t = GNSSDegradationTransform(R=0.5, model="uniform", seed=stage_seed)
        env = torch_env(t, seed=env_seed)
        return env.rollout(30, accelerate, break_when_any_done=False)[OBS]

    global_state = torch.random.get_rng_state()
    a, b, c = first_observations(0), first_observations(0), first_observations(5)
    assert torch.equal(a, b) and not torch.equal(a[0], c[0])
    assert not torch.equal(a, first_observations(0, stage_seed=3))  # a stage seed is a salt
    assert torch.equal(torch.random.get_rng_state(), global_state)


def test_cbf_keys_and_rates() -> None:
    env = torch_env(Compose(GNSSDegradationTransform(R=0.5), CBFActionFilterTransform(R_max=1.0)))
    rollout = env.rollout(60, break_when_any_done=False)
    nxt = rollout["next", "agents", "info", "cbf"]
    assert torch.equal(nxt["nominal_action"], rollout[ACTION])
    overridden = nxt["overridden"].squeeze(-1)
    assert torch.equal(overridden, nxt["filtered_action"] != nxt["nominal_action"])
    active = rollout[ACTIVE].squeeze(-1)
    assert not (overridden & ~active).any() and overridden.any()
    assert not (nxt["infeasible"].squeeze(-1) & ~active).any()
    # Decision keys carried to the root of the next step describe the previous decision.
    assert torch.equal(rollout["agents", "info", "cbf", "overridden"][:, 1:], nxt["overridden"][:, :-1])
    rates = cbf_rates(rollout)
    assert rates["decisions"] == active.sum()
    assert rates["override_rate"].item() == pytest.approx(overridden.sum().item() / active.sum().item())
    per_row = cbf_rates(rollout, batch_dims=1)
    assert per_row["override_rate"].shape == (2,)
    # The filtered action is what the base env flew: replay it on a bare env.
    bare = TransformedEnv(UASSepTorchEnv(num_envs=2, scenario=CROSSING, seed=0),
                          GNSSDegradationTransform(R=0.5))
    td = bare.reset()
    for t in range(60):
        td[ACTION] = nxt["filtered_action"][:, t]
        td = bare.step(td)["next"]
        assert torch.equal(td[OBS], rollout[("next", *OBS)][:, t])


class _Foreign(Transform):
    """A user's transform that changes nothing (the stage transforms after it run post hoc)."""

    def _call(self, next_tensordict):  # type: ignore[no-untyped-def]
        return next_tensordict

    def _reset(self, tensordict, tensordict_reset):  # type: ignore[no-untyped-def]
        return tensordict_reset


def test_a_post_hoc_cbf_transform_needs_its_own_observation_keys() -> None:
    """After a foreign transform the filter decides on the slack it wrote at observation time;
    handed to the simulator, the simulator decides (the key is not needed)."""
    env = torch_env(Compose(_Foreign(), CBFActionFilterTransform(R_max=0.5)))
    td = env.reset().exclude(("agents", "info", "cbf", "slack"))
    td[ACTION] = torch.ones(2, env.base_env.n_flights, dtype=torch.long)
    with pytest.raises(KeyError, match="slack"):
        env.step(td)
    handed = torch_env(CBFActionFilterTransform(R_max=0.5))
    td = handed.reset().exclude(("agents", "info", "cbf", "slack"))
    td[ACTION] = torch.ones(2, handed.base_env.n_flights, dtype=torch.long)
    assert handed.transform.plan is not None
    assert ("agents", "info", "cbf", "filtered_action") in handed.step(td)["next"].keys(True)


def test_transform_and_wrapper_agree_on_identical_inputs() -> None:
    gym_env = ObservationFilter(CBFActionFilter(GNSSDegradation(
        gym.make("UASSep-v0", scenario=CROSSING), R=0.5, model="uniform"), R_max=0.4), R_max=0.5)
    trl_env = TransformedEnv(UASSepTorchEnv(num_envs=1, scenario=CROSSING), Compose(
        GNSSDegradationTransform(R=0.5, model="uniform"), CBFActionFilterTransform(R_max=0.4),
        ObservationFilterTransform(R_max=0.5)))
    seed = 12
    obs, _ = gym_env.reset(seed=seed)
    trl_env.set_seed(seed)  # the stages' streams follow the env seed, as in the wrappers
    td = trl_env.reset()
    rng = np.random.default_rng(0)
    overrides = 0
    for _ in range(80):
        assert np.array_equal(obs["observation"], td[OBS][0].numpy())
        nominal = rng.integers(0, 3, gym_env.unwrapped.n_flights)
        td[ACTION] = torch.as_tensor(nominal).unsqueeze(0)
        obs, reward, *_, info = gym_env.step(nominal)
        td = trl_env.step(td)
        nxt = td["next"]
        assert np.array_equal(info["cbf"]["filtered_action"],
                              nxt["agents", "info", "cbf", "filtered_action"][0].numpy())
        assert reward == pytest.approx(float(nxt["agents", "reward"].sum()), rel=1e-6)
        overrides += int(info["cbf"]["overridden"].sum())
        td = nxt
    assert overrides > 0


@pytest.mark.parametrize(("factory", "error"), [
    (lambda: GNSSDegradationTransform(R=1.5), ValueError),
    (lambda: GNSSDegradationTransform(R=torch.tensor([0.5, -0.5])), ValueError),
    (lambda: GNSSDegradationTransform(R=0.5, model="x"), ValueError),
    (lambda: ObservationFilterTransform(R_max=0.5, solver="x"), ValueError),
    (lambda: CBFActionFilterTransform(R_max=0.5, gamma=torch.tensor([0.2, 1.0])), ValueError),
    (lambda: CBFActionFilterTransform(R_max=0.5, alpha_s=-1.0), ValueError),
])
def test_bad_arguments(factory, error: type) -> None:
    with pytest.raises(error):
        factory()


def test_per_row_parameter_of_the_wrong_batch_size() -> None:
    env = torch_env(GNSSDegradationTransform(R=torch.tensor([0.1, 0.2, 0.3])))
    with pytest.raises(ValueError, match="batch shape"):
        env.reset()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_cpu() -> None:
    def rollout(device: str):
        t = Compose(GNSSDegradationTransform(R=0.5, model="uniform", seed=0),
                    CBFActionFilterTransform(R_max=0.5), ObservationFilterTransform(R_max=0.5))
        env = TransformedEnv(UASSepTorchEnv(num_envs=4, scenario=CROSSING, seed=0, device=device), t)
        return env.rollout(30, break_when_any_done=False).cpu()

    cpu, cuda = rollout("cpu"), rollout("cuda")
    assert torch.allclose(cpu[OBS], cuda[OBS], atol=1e-3)
