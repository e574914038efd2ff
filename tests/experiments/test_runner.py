"""Chunk planning, paired seeds, per-row configurations, and agreement with evaluate()."""

from __future__ import annotations

import math

import pytest
import torch
from uas_sep_env.baselines import HoldSpeed, RuleBasedPolicy

from uas_sep_env.apps.evaluation import evaluate
from uas_sep_env.apps.experiments import Chunk, SweepDefinition, WorkUnit, plan_chunks, run_chunk
from uas_sep_env.apps.experiments.runner import _layout, scenario_of
from uas_sep_env.stages.transforms import (
    CBFActionFilterTransform,
    GNSSDegradationTransform,
    ObservationFilterTransform,
)

SAFETY = ("nmac_count", "mean_min_separation_m", "flights_completed", "mean_flight_time_s", "time_s")


def _run(sweep: SweepDefinition, chunk: Chunk, policy) -> dict[tuple[str, int], dict]:  # type: ignore[no-untyped-def]
    out: list[dict] = []
    run_chunk(chunk, sweep, policy, out.extend)
    assert len(out) == len(chunk.units)
    return {(r["config"], r["episode"]): r for r in out}


def test_plan_covers_every_unit_once(tiny_sweep: SweepDefinition) -> None:
    configs = tiny_sweep.configurations()
    for rows in (1, 4, 7, 512):
        chunks = plan_chunks(tiny_sweep, rows_per_chunk=rows)
        units = [u for c in chunks for u in c.units]
        assert len(units) == len(set(units)) == tiny_sweep.total_episodes
        assert all(len(c.units) <= rows for c in chunks)
        assert all(configs[u.config].filter == c.filter for c in chunks for u in c.units)
        assert [c.index for c in chunks] == list(range(len(chunks)))
    # episode-major: per filter, episodes never go back; chunks interleave by first episode
    chunks = plan_chunks(tiny_sweep, rows_per_chunk=4)
    for f in tiny_sweep.filters:
        episodes = [u.episode for c in chunks if c.filter == f for u in c.units]
        assert episodes == sorted(episodes)
    firsts = [c.units[0].episode for c in chunks]
    assert firsts == sorted(firsts)


def test_with_workers_the_last_chunk_is_shared(tiny_sweep: SweepDefinition) -> None:
    one = plan_chunks(tiny_sweep, rows_per_chunk=7)
    for workers in (2, 3):
        many = plan_chunks(tiny_sweep, rows_per_chunk=7, workers=workers)
        assert many[:len(one) - 1] == one[:-1]
        tail = many[len(one) - 1:]
        assert len(tail) == workers and all(c.filter == one[-1].filter for c in tail)
        assert [u for c in tail for u in c.units] == list(one[-1].units)
        assert [c.index for c in many] == list(range(len(many)))
        assert max(len(c.units) for c in tail) - min(len(c.units) for c in tail) <= 1
    assert len(plan_chunks(tiny_sweep, rows_per_chunk=1, workers=2)) == len(plan_chunks(tiny_sweep, rows_per_chunk=1))
    with pytest.raises(ValueError, match="workers"):
        plan_chunks(tiny_sweep, workers=0)


def test_plan_skips_done_units(tiny_sweep: SweepDefinition) -> None:
    configs = tiny_sweep.configurations()
    done = {(c.key, 0) for c in configs} | {(configs[3].key, 2)}
    units = [u for c in plan_chunks(tiny_sweep, done, 5) for u in c.units]
    assert len(units) == tiny_sweep.total_episodes - len(done)
    assert all((configs[u.config].key, u.episode) not in done for u in units)
    with pytest.raises(ValueError, match="rows_per_chunk"):
        plan_chunks(tiny_sweep, rows_per_chunk=0)


def test_paired_seeds_same_traffic_in_every_configuration(tiny_sweep: SweepDefinition) -> None:
    """With a policy that ignores observations, degradation and the observation filter cannot
    change the flight: episode k must then give identical outcomes in every such configuration,
    and different episodes different traffic."""
    configs = tiny_sweep.configurations()
    none = [i for i, c in enumerate(configs) if c.filter == "none"]
    obs = [i for i, c in enumerate(configs) if c.filter == "observation"]
    hold = HoldSpeed()
    a = _run(tiny_sweep, Chunk(0, "none", tuple(WorkUnit(i, k) for k in range(2) for i in none)), hold)
    b = _run(tiny_sweep, Chunk(1, "observation", tuple(WorkUnit(i, k) for k in (1, 0) for i in obs)), hold)
    records = {**a, **b}
    for k in range(2):
        outcomes = {tuple(r[m] for m in SAFETY) for (_, e), r in records.items() if e == k}
        assert len(outcomes) == 1, f"episode {k} differs between configurations"
        assert {r["seed"] for (_, e), r in records.items() if e == k} == {tiny_sweep.seed + k}
    per_episode = {tuple(r[m] for m in SAFETY) for r in records.values()}
    assert len(per_episode) == 2  # two seeds, two different traffic samples


def test_record_does_not_depend_on_chunk_composition(tiny_sweep: SweepDefinition) -> None:
    """A row's record depends on its configuration and seed only (per-row R, R_max, alpha)."""
    configs = tiny_sweep.configurations()
    act = [i for i, c in enumerate(configs) if c.filter == "action"]
    policy = RuleBasedPolicy(_layout(tiny_sweep, scenario_of(tiny_sweep)))
    together = _run(tiny_sweep, Chunk(0, "action", tuple(WorkUnit(i, k) for k in range(2) for i in act)), policy)
    for i in act[-1:]:  # R = 0.5, R_max = 0.7: the most filter activity
        alone = _run(tiny_sweep, Chunk(1, "action", (WorkUnit(i, 1),)), policy)
        key = (configs[i].key, 1)
        assert alone[key] == together[key]
    rates = [r["override_rate"] for r in together.values()]
    assert all(0.0 <= x <= 1.0 for x in rates) and any(x > 0 for x in rates)


@pytest.mark.parametrize("filter_name", ["none", "observation", "action"])
def test_records_match_evaluate_with_the_transform_stack(tiny_sweep: SweepDefinition, filter_name: str) -> None:
    """The sweep's episode records equal evaluate()'s with the same transforms (scalar
    parameters there, per-row tensors here)."""
    configs = tiny_sweep.configurations()
    index = next(i for i, c in enumerate(configs) if c.filter == filter_name and c.R == 0.5)
    config = configs[index]
    scenario = scenario_of(tiny_sweep)
    policy = RuleBasedPolicy(_layout(tiny_sweep, scenario))
    ours = _run(tiny_sweep, Chunk(0, filter_name, (WorkUnit(index, 0), WorkUnit(index, 1))), policy)
    stack: list = [lambda: GNSSDegradationTransform(config.R)]
    if filter_name == "observation":
        stack.append(lambda: ObservationFilterTransform(config.R_max, alpha_s=config.alpha_s))
    elif filter_name == "action":
        stack.append(lambda: CBFActionFilterTransform(config.R_max, alpha_s=config.alpha_s,
                                                           gamma=config.gamma))
    theirs = evaluate(policy, episodes=2, seed=tiny_sweep.seed, transforms=stack, scenario=scenario, progress=False)
    for k, episode in enumerate(theirs.episodes):
        record = ours[(config.key, k)]
        for name, value in vars(episode).items():
            if isinstance(value, float) and math.isnan(value):
                assert math.isnan(record[name]), name
            else:
                assert record[name] == pytest.approx(value), name


def test_run_chunk_rejects_mixed_filters(tiny_sweep: SweepDefinition) -> None:
    configs = tiny_sweep.configurations()
    i_none = next(i for i, c in enumerate(configs) if c.filter == "none")
    i_obs = next(i for i, c in enumerate(configs) if c.filter == "observation")
    with pytest.raises(ValueError, match="mixes filters"):
        run_chunk(Chunk(0, "none", (WorkUnit(i_none, 0), WorkUnit(i_obs, 0))), tiny_sweep, HoldSpeed(),
                  lambda r: None)


def test_stop_request_aborts_a_chunk(tiny_sweep: SweepDefinition) -> None:
    chunk = plan_chunks(tiny_sweep, rows_per_chunk=4)[0]
    with pytest.raises(RuntimeError, match="stopped"):
        run_chunk(chunk, tiny_sweep, HoldSpeed(), lambda r: None, should_stop=lambda: True)
    assert torch.get_num_threads() >= 1


@pytest.mark.parametrize("model", ["probabilistic", "uniform"])
def test_random_models_do_not_depend_on_the_chunking(tiny_sweep: SweepDefinition, model: str) -> None:
    """A record depends only on its configuration and episode seed: the random threat models
    draw from the episode seed (counter-based streams), not from a chunk's generator."""
    sweep = tiny_sweep.with_overrides(degradation={**tiny_sweep.to_dict()["degradation"], "model": model})
    policy = RuleBasedPolicy(_layout(sweep, scenario_of(sweep)))
    by_chunking = []
    for rows in (3, 7):
        out: dict = {}
        for chunk in plan_chunks(sweep, rows_per_chunk=rows):
            out.update(_run(sweep, chunk, policy))
        by_chunking.append(out)
    assert by_chunking[0].keys() == by_chunking[1].keys()
    for key, record in by_chunking[0].items():
        assert record == by_chunking[1][key], key


@pytest.mark.parametrize(("sweep_filter", "stack_filter", "params"), [
    ("predictive", "predictive", {}),
    ("predictive_nominal", "predictive", {"fallback": "nominal"}),
    ("predictive_row", "predictive_row", {}),
    ("observation+predictive", "observation+predictive", {}),
])
def test_predictive_filters_sweep_like_the_stage_stack(tiny_sweep: SweepDefinition, sweep_filter: str,
                                                       stack_filter: str, params: dict) -> None:
    """Each predictive sweep filter flies exactly what ``StageStack`` (the CLI, studies,
    wrappers) flies under that name and parameters."""
    import dataclasses

    from uas_sep_env.stages.stack import StageStack

    sweep = dataclasses.replace(tiny_sweep, filters=(sweep_filter,))
    configs = sweep.configurations()
    index = next(i for i, c in enumerate(configs) if c.R == 0.5)
    config = configs[index]
    assert config.filter == sweep_filter and config.gamma is None
    scenario = scenario_of(sweep)
    policy = RuleBasedPolicy(_layout(sweep, scenario))
    ours = _run(sweep, Chunk(0, sweep_filter, (WorkUnit(index, 0),)), policy)
    stack = StageStack(threat="adversarial", R=config.R, filter=stack_filter, R_max=config.R_max,
                       filter_params={"alpha_s": config.alpha_s, **params})
    theirs = evaluate(policy, episodes=1, seed=sweep.seed, transforms=stack.transforms(), scenario=scenario,
                      progress=False)
    record = ours[(config.key, 0)]
    for name in (*SAFETY, "override_rate", "infeasible_rate"):
        assert record[name] == pytest.approx(getattr(theirs.episodes[0], name)), name
    assert record["override_rate"] > 0
