"""StageStack: one value for "threat at R, then filter(s) at R_max", including an observation
filter and an action filter combined (``"observation+predictive"``)."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import check_env_specs

import uas_sep_env  # noqa: F401
from tests.conftest import QUICK
from uas_sep_env import UASSepTorchEnv
from uas_sep_env.keys import OBSERVATION_KEY, report_key
from uas_sep_env.stages import PredictiveSafetyFilter, StageTransform, WorstCaseObservationFilter
from uas_sep_env.stages.stack import StageStack, split_filter

COMBINED = StageStack(threat="adversarial", R=0.6, filter="observation+predictive", R_max=0.7,
                      filter_params={"alpha_s": 5.0, "solver": "paper", "horizon_s": 20})


def test_action_filter_sits_inside_the_observation_filter() -> None:
    stages = COMBINED.stages()
    assert [type(s) for s in stages[1:]] == [PredictiveSafetyFilter, WorstCaseObservationFilter]
    assert stages[1].horizon_s == 20 and stages[2].R_max == 0.7
    assert COMBINED.filters == ("observation", "predictive")
    assert StageStack(filter="predictive+observation").stages()[0].role == "action_filter"


@pytest.mark.parametrize(("name", "params", "message"), [
    ("observation+observation", {}, "distinct"), ("action+predictive", {}, "at most one"),
    ("observation+", {}, "distinct"), ("none+action", {}, "distinct"),
    ("observation+adversarial", {}, "threat model"), ("observation+bogus", {}, "unknown"),
    ("observation+predictive", {"gamma": 0.2}, "accepted by none"),
])
def test_bad_combinations(name: str, params: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        StageStack(filter=name, filter_params=params)
    with pytest.raises(TypeError):
        split_filter(3)  # type: ignore[arg-type]


def test_combined_stack_passes_the_checkers() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(COMBINED.wrap(gym.make("UASSep-v0", scenario=QUICK)), skip_render_check=True)
    env = TransformedEnv(UASSepTorchEnv(num_envs=2, scenario=QUICK, seed=0),
                         Compose(*[t() for t in COMBINED.transforms()]))
    check_env_specs(env, seed=0)


def test_the_action_filter_checks_the_degraded_observation_not_the_worst_case() -> None:
    """Under fixed nominal actions the combined stack flies exactly what the predictive filter
    alone flies (it certifies against the degraded observation, not against the observation
    filter's worst case widened again); only the policy's input differs."""
    alone = StageStack(threat="adversarial", R=0.6, filter="predictive", R_max=0.7,
                       filter_params={"horizon_s": 20})

    overridden: list[torch.Tensor] = []

    def run(stack: StageStack) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        env = TransformedEnv(UASSepTorchEnv(num_envs=2, scenario=QUICK, seed=5),
                             Compose(*[StageTransform(s) for s in stack.stages()]))
        td = env.reset()
        actions, observations = [], []
        shape = td[OBSERVATION_KEY].shape[:2]
        codes = torch.from_numpy(np.random.default_rng(1).choice(3, size=(150, *shape), p=[0.2, 0.3, 0.5]))
        for step in codes:
            td["agents", "action"] = step
            td = env.step(td)
            actions.append(td[report_key("predictive", "filtered_action")].clone())
            overridden.append(td[report_key("predictive", "overridden")].clone())
            observations.append(td[("next", *OBSERVATION_KEY)].clone())
            td = env.step_mdp(td)
        return actions, observations

    a_combined, o_combined = run(COMBINED)
    a_alone, o_alone = run(alone)
    assert all(torch.equal(x, y) for x, y in zip(a_combined, a_alone, strict=True))
    assert any(not torch.equal(x, y) for x, y in zip(o_combined, o_alone, strict=True))
    overrides = sum(int(x.sum()) for x in overridden)
    assert overrides > 0  # the filter did intervene, so the equality above means something
