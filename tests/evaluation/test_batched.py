"""Settings flown together in one batch give exactly the records each gives flown alone."""

from __future__ import annotations

import pytest
from uas_sep_env.baselines import RandomPolicy, RuleBasedPolicy

from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv
from uas_sep_env.apps.evaluation import evaluate
from uas_sep_env.apps.evaluation.batched import batch_groups, fly_stacks
from uas_sep_env.stages.stack import StageStack


@pytest.mark.parametrize("filter_name", ["none", "action", "observation"])
def test_fly_stacks_equals_evaluate_per_stack(tiny_scenario, filter_name: str) -> None:  # type: ignore[no-untyped-def]
    layout = UASSepTorchEnv(num_envs=1, scenario=tiny_scenario).layout
    stacks = [StageStack(threat="adversarial", R=R, filter=filter_name, R_max=r_max)
              for R, r_max in ((0.3, 0.7), (1.0, 0.4), (0.6, 0.7))]
    policy = RuleBasedPolicy(layout)
    together = fly_stacks(policy, stacks, episodes=3, seed=11, scenario=tiny_scenario)
    for stack, records in zip(stacks, together, strict=True):
        alone = evaluate(policy, episodes=3, seed=11, transforms=stack.transforms(), scenario=tiny_scenario,
                         progress=False)
        assert records == alone.episodes, stack.label()
    assert [r.seed for r in together[1]] == [11, 12, 13]


def test_batch_groups_and_refusals(tiny_scenario) -> None:  # type: ignore[no-untyped-def]
    a = StageStack(threat="adversarial", R=0.5)
    b = StageStack(threat="adversarial", R=1.0)
    c = StageStack(threat="adversarial", R=0.5, filter="action")
    assert batch_groups([a, c, b], episodes=10, rows=20) == [[0, 2], [1]]
    assert batch_groups([a, c, b], episodes=10, rows=10) == [[0], [1], [2]]
    with pytest.raises(ValueError, match="only in R and R_max"):
        fly_stacks(RandomPolicy(seed=0), [a, c], episodes=1, scenario=tiny_scenario)
    with pytest.raises(ValueError, match="episodes"):
        fly_stacks(RandomPolicy(seed=0), [a], episodes=0, scenario=tiny_scenario)
