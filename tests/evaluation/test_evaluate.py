"""The evaluation API on a tiny scenario: records, seeding, transforms, CBF aggregation."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDictBase
from torchrl.envs import Transform
from uas_sep_env.baselines import HoldSpeed, RandomPolicy

from uas_sep_env.apps.evaluation import METRICS, EvaluationResult, evaluate
from uas_sep_env.stages import ActionStage, Assessment, StageContext, StageTransform


def test_records_and_summary(tiny_scenario, tmp_path) -> None:  # type: ignore[no-untyped-def]
    result = evaluate(
        HoldSpeed(), episodes=5, seed=3, num_envs=2, scenario=tiny_scenario, progress=False
    )
    assert isinstance(result, EvaluationResult)
    assert [e.seed for e in result.episodes] == [3, 4, 5, 6, 7]
    for e in result.episodes:
        assert e.flights_total == tiny_scenario.n_flights
        assert e.flights_completed == e.flights_total and e.completed_fraction == 1.0
        assert e.mean_delay_s == pytest.approx(0.0, abs=1e-3)
        assert e.speed_changes == 0
        assert e.decisions > 0
        assert math.isnan(e.override_rate) and math.isnan(e.infeasible_rate)
    summary = result.summary()
    assert set(summary) == set(METRICS)
    mean, se = summary["nmac_count"]
    assert mean == pytest.approx(sum(e.nmac_count for e in result.episodes) / 5)
    assert se >= 0
    assert "nmac_count" in result.format_summary()
    result.to_csv(tmp_path / "r.csv")
    assert len((tmp_path / "r.csv").read_text().splitlines()) == 6


def test_same_seeds_same_traffic_regardless_of_batching(tiny_scenario) -> None:  # type: ignore[no-untyped-def]
    a = evaluate(
        HoldSpeed(), episodes=4, seed=10, num_envs=4, scenario=tiny_scenario, progress=False
    )
    b = evaluate(
        HoldSpeed(), episodes=4, seed=10, num_envs=3, scenario=tiny_scenario, progress=False
    )
    assert a.episodes == b.episodes


def test_random_policy_is_reproducible(tiny_scenario) -> None:  # type: ignore[no-untyped-def]
    a = evaluate(RandomPolicy(seed=1), episodes=3, seed=0, scenario=tiny_scenario, progress=False)
    b = evaluate(RandomPolicy(seed=1), episodes=3, seed=0, scenario=tiny_scenario, progress=False)
    assert a.episodes == b.episodes
    assert all(e.speed_changes > 0 for e in a.episodes)


class _NoAccelerate(ActionStage):
    """Certifies every code but accelerate, and none in odd-numbered slots (tests aggregation)."""

    report_key = "no_accelerate"

    def assess(self, ctx: StageContext) -> Assessment:
        slack = torch.ones((*ctx.active.shape, 3))
        slack[..., 2] = -1.0
        slack[:, 1::2] = -1.0
        return Assessment(slack, {})


def _accelerate(td: TensorDictBase) -> TensorDictBase:
    td.set(("agents", "action"), torch.full(td.get(("agents", "active")).shape[:-1], 2, dtype=torch.long))
    return td


class _ShiftObservation(Transform):
    """A harmless observation transform: proves the stack is applied."""

    def __init__(self) -> None:
        super().__init__(in_keys=[("agents", "observation")], out_keys=[("agents", "observation")])
        self.calls = 0

    def _apply_transform(self, obs: torch.Tensor) -> torch.Tensor:
        return obs

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._call(tensordict_reset)


def test_transform_stack_and_action_stage_reports(tiny_scenario) -> None:  # type: ignore[no-untyped-def]
    plain = evaluate(_accelerate, episodes=2, seed=0, scenario=tiny_scenario, progress=False)
    stacked = evaluate(
        _accelerate,
        episodes=2,
        seed=0,
        scenario=tiny_scenario,
        progress=False,
        transforms=[_ShiftObservation(), lambda: StageTransform(_NoAccelerate())],
    )
    for p, s in zip(plain.episodes, stacked.episodes, strict=True):
        assert p.decisions > 0 and s.decisions > 0
        # Even slots are overridden (accelerate -> hold); odd slots are infeasible and keep
        # their nominal code (least-violating: every code has the same slack, the nominal wins).
        assert 0.2 < s.override_rate < 0.8 and 0.2 < s.infeasible_rate < 0.8
        assert s.override_rate + s.infeasible_rate == pytest.approx(1.0)
        assert s.speed_changes < p.speed_changes
    assert not math.isnan(stacked.summary()["override_rate"][0])
    assert math.isnan(plain.summary()["override_rate"][0])


def test_ppo_policy_and_module_agree(tiny_scenario) -> None:  # type: ignore[no-untyped-def]
    from uas_sep_env.baselines.ppo import PPOPolicy, make_networks

    from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv

    layout = UASSepTorchEnv(num_envs=1, scenario=tiny_scenario).layout
    torch.manual_seed(0)
    actor, _ = make_networks(layout)
    policy = PPOPolicy(actor)
    a = evaluate(policy, episodes=2, seed=0, scenario=tiny_scenario, progress=False)
    b = evaluate(policy.as_module(), episodes=2, seed=0, scenario=tiny_scenario, progress=False)
    assert [e.nmac_count for e in a.episodes] == [e.nmac_count for e in b.episodes]
    assert [e.speed_changes for e in a.episodes] == [e.speed_changes for e in b.episodes]


def test_bad_arguments(tiny_scenario) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError):
        evaluate(HoldSpeed(), episodes=0, scenario=tiny_scenario)
    with pytest.raises(ValueError):
        evaluate(HoldSpeed(), episodes=1, num_envs=0, scenario=tiny_scenario)
    with pytest.raises(TypeError):
        evaluate(HoldSpeed(), episodes=1, seed=1.5, scenario=tiny_scenario)  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        evaluate(
            HoldSpeed(), episodes=1, transforms=["nope"], scenario=tiny_scenario, progress=False
        )
    with pytest.raises(TypeError):
        evaluate(42, episodes=1, scenario=tiny_scenario)


def test_with_the_filters_transforms(tiny_scenario) -> None:  # type: ignore[no-untyped-def]
    filters = pytest.importorskip("uas_sep_env.filters")
    plain = evaluate(HoldSpeed(), episodes=2, seed=0, scenario=tiny_scenario, progress=False)
    r0 = evaluate(HoldSpeed(), episodes=2, seed=0, scenario=tiny_scenario, progress=False,
                  transforms=[lambda: filters.GNSSDegradationTransform(0.0)])
    assert [e.nmac_count for e in r0.episodes] == [e.nmac_count for e in plain.episodes]
    cbf = evaluate(HoldSpeed(), episodes=2, seed=0, scenario=tiny_scenario, progress=False,
                   transforms=[lambda: filters.GNSSDegradationTransform(0.5),
                               lambda: filters.CBFActionFilterTransform(R_max=0.5)])
    for e in cbf.episodes:
        assert 0.0 <= e.override_rate <= 1.0 and 0.0 <= e.infeasible_rate <= 1.0
