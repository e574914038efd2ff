"""The stage registry: names, deprecated aliases, factories, registration rules, and a stage
defined in one file running through every adapter."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from torchrl.envs import TransformedEnv

import uas_sep_env  # noqa: F401
from uas_sep_env import UASSepTorchEnv
from uas_sep_env.bounds import GNSSBounds
from uas_sep_env.stages import (
    AdversarialDegradation,
    ObservationStage,
    StageContext,
    StageTransform,
    StageWrapper,
    VectorStageWrapper,
    make_filter,
    make_threat,
    register_stage,
    stage_class,
    stage_names,
)


def test_built_in_names() -> None:
    assert {"adversarial", "contamination", "uniform"} <= set(stage_names("threat"))
    assert "observation" in stage_names("observation_filter")
    assert "action" in stage_names("action_filter")


def test_unknown_names_list_the_choices() -> None:
    with pytest.raises(ValueError, match="adversarial"):
        make_threat("gaussian", 0.5)
    with pytest.raises(ValueError, match="threat model"):
        make_filter("adversarial", 0.5)
    with pytest.raises(TypeError):
        make_threat(3, 0.5)


def test_threat_aliases_warn_and_resolve() -> None:
    with pytest.warns(DeprecationWarning, match="contamination"):
        assert stage_class("probabilistic").name == "contamination"


def test_one_name_per_filter() -> None:
    """The former filter name 'cbf' is refused everywhere, with the current name in the message;
    unknown filter names list the filters, not the threat models."""
    import warnings

    from uas_sep_env.stages.stack import StageStack

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # refused, not deprecated
        for build in (lambda: make_filter("cbf", 0.5), lambda: StageStack(filter="cbf")):
            with pytest.raises(ValueError, match="'cbf' was renamed 'action'"):
                build()
    with pytest.raises(ValueError, match="unknown filter 'CBF'") as info:
        make_filter("CBF", 0.5)
    assert "observation" in str(info.value) and "adversarial" not in str(info.value)


def test_legacy_kappa_keywords_fold_into_bounds() -> None:
    with pytest.warns(DeprecationWarning, match="bounds"):
        stage = make_threat("adversarial", 0.5, kappa_pos_m=30.0, kappa_speed_mps=1.0)
    assert stage.bounds == GNSSBounds(30.0, 1.0)


def test_registration_rules() -> None:
    with pytest.raises(TypeError):
        register_stage("not_a_stage", example={})(int)  # type: ignore[arg-type]

    class Lost(ObservationStage):
        role = "wizard"

    with pytest.raises(TypeError, match="role"):
        register_stage("lost", example={})(Lost)

    class Clash(ObservationStage):
        role = "threat"

    with pytest.raises(ValueError, match="already registered"):
        register_stage("adversarial", example={})(Clash)


def test_fresh_copies_share_no_state() -> None:
    stage = AdversarialDegradation(torch.tensor([0.1, 0.2]))
    copy = stage.fresh()
    assert copy is not stage and copy.arguments()["R"] is stage.arguments()["R"]
    assert repr(copy).startswith("AdversarialDegradation(R=")


class ShiftEast(ObservationStage):
    """A toy threat model in one class: every intruder seen ``offset_m`` further east."""

    role = "threat"

    def __init__(self, offset_m: float, *, layout=None, seed=None) -> None:  # type: ignore[no-untyped-def]
        super().__init__(layout, seed)
        self.offset_m = float(offset_m)
        self._record(offset_m=self.offset_m)

    def margins(self):  # type: ignore[no-untyped-def]
        from uas_sep_env.stages import Margins

        return Margins(position_m=abs(self.offset_m))

    def transform(self, ctx: StageContext) -> torch.Tensor:
        out = ctx.observation.clone()
        pairs = ctx.pairs()
        layout = ctx.layout
        column = layout.own_size + pairs.slot * layout.intruder_size + layout.intruder_index("rel_east")
        flat = out.view(-1, layout.size)
        flat[pairs.row, column] += self.offset_m
        return out


def test_a_stage_in_one_class_runs_through_every_adapter() -> None:
    stage = ShiftEast(25.0)
    single = StageWrapper(gym.make("UASSep-v0"), stage)
    obs, _ = single.reset(seed=0)
    for _ in range(200):
        obs, *_ = single.step(np.ones(65, dtype=np.int64))
    assert single.observation_space.contains(obs)
    vector = VectorStageWrapper(gym.make_vec("UASSep-v0", num_envs=2,
                                             vectorization_mode="vector_entry_point"), stage)
    vobs, _ = vector.reset(seed=0)
    env = TransformedEnv(UASSepTorchEnv(num_envs=2, seed=0), StageTransform(stage))
    td = env.reset()
    for _ in range(200):
        vobs, *_ = vector.step(np.ones((2, 65), dtype=np.int64))
        td["agents", "action"] = torch.ones(2, 65, dtype=torch.long)
        td = env.step(td)["next"]
    assert np.array_equal(vobs["observation"][0], obs["observation"])
    assert np.array_equal(td["agents", "observation"].numpy(), vobs["observation"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from gymnasium.utils.env_checker import check_env

        check_env(StageWrapper(gym.make("UASSep-v0"), stage), skip_render_check=True)


def test_adapters_reject_wrong_targets() -> None:
    stage = AdversarialDegradation(0.5)
    with pytest.raises(TypeError, match="vector"):
        StageWrapper(gym.make_vec("UASSep-v0", num_envs=2, vectorization_mode="vector_entry_point"), stage)
    with pytest.raises(TypeError, match="VectorEnv"):
        VectorStageWrapper(gym.make("UASSep-v0"), stage)
    with pytest.raises(TypeError, match="Stage"):
        StageWrapper(gym.make("UASSep-v0"), "adversarial")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="Stage"):
        StageTransform(0.5)  # type: ignore[arg-type]


def test_adapters_reject_non_finite_observations() -> None:
    class NaNSensor(gym.ObservationWrapper):
        def observation(self, observation):  # type: ignore[no-untyped-def]
            rows = observation["observation"].copy()
            rows[0, 0] = np.nan
            return {**observation, "observation": rows}

    env = StageWrapper(NaNSensor(gym.make("UASSep-v0")), AdversarialDegradation(0.5))
    with pytest.raises(ValueError, match="finite"):
        env.reset(seed=0)
    transform = StageTransform(AdversarialDegradation(0.5))
    td = UASSepTorchEnv(num_envs=1, seed=0).reset()
    td["agents", "observation"][0, 0, 0] = float("inf")
    with pytest.raises(ValueError, match="finite"):
        transform(td)
