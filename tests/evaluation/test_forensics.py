"""Encounter forensics: the windows agree with the simulator, the classes with hand-built
windows, the replays with the original runs; and the minimal two-aircraft reproduction of
Algorithm 1's lockstep."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from torchrl.envs import Compose, TransformedEnv
from uas_sep_env.baselines import HoldSpeed, RandomPolicy
from uas_sep_env.baselines.registry import make_policy

from tests.conftest import QUICK
from uas_sep_env import UASSepTorchEnv
from uas_sep_env.apps.evaluation import evaluate, run_episodes
from uas_sep_env.apps.evaluation.classify import classify
from uas_sep_env.apps.evaluation.counterfactual import FilterExemption
from uas_sep_env.apps.evaluation.encounters import EncounterWindow
from uas_sep_env.apps.evaluation.forensics import trace
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.scenario import Route, Scenario
from uas_sep_env.simulator.dynamics import next_speed
from uas_sep_env.stages import StageTransform, make_filter, make_threat


def _pair(angle_deg: float = 135.0, second_start_m: float = 1175.0) -> Scenario:
    """Two flights, one per route, both spawning at t = 0 and crossing at the origin."""
    h = math.radians(angle_deg)
    c, s = math.cos(h), math.sin(h)
    return Scenario(name="pair", routes=(
        Route("a", ((-1200.0, 0.0), (1500.0, 0.0)), 1),
        Route("b", ((-second_start_m * c, -second_start_m * s), (1500.0 * c, 1500.0 * s)), 1)),
        spawn_window_s=1.0, time_limit_s=300)


def _cbf(r_max: float = 0.3):  # type: ignore[no-untyped-def]
    return lambda: StageTransform(make_filter("action", r_max))


def _threat(R: float = 0.3):  # type: ignore[no-untyped-def]
    return lambda: StageTransform(make_threat("adversarial", R))


@pytest.fixture(scope="module")
def hold_under_cbf():  # type: ignore[no-untyped-def]
    return trace(HoldSpeed(), [_threat(), _cbf()], episodes=2, seed=4, scenario=QUICK, window_s=40, replay_s=15)


def test_every_nmac_is_traced_once(hold_under_cbf) -> None:  # type: ignore[no-untyped-def]
    reference = evaluate(HoldSpeed(), episodes=2, seed=4, transforms=[_threat(), _cbf()], scenario=QUICK,
                         progress=False)
    assert len(hold_under_cbf.incidents) == sum(e.nmac_count for e in reference.episodes) > 0
    seeds = [i.window.seed for i in hold_under_cbf.incidents]
    assert all(4 <= s < 6 for s in seeds)
    assert hold_under_cbf.tally.decisions == sum(e.decisions for e in reference.episodes)
    overrides = sum(round(e.override_rate * e.decisions) for e in reference.episodes)
    assert hold_under_cbf.tally.overrides == overrides


def test_windows_follow_the_simulator(hold_under_cbf) -> None:  # type: ignore[no-untyped-def]
    for incident in hold_under_cbf.incidents:
        w = incident.window
        sep = w.separation_m()
        assert sep[-1] < 100.0 and w.time_s[-1] == w.onset_s
        assert np.all(np.diff(w.time_s) == 1.0)
        if w.frames > 1 and w.active[:, -2].all():
            assert sep[-2] >= 100.0  # the NMAC begins at the last frame
        # Speeds follow the applied codes (the environment's speed law) while flying.
        flying = w.active[:, :-1] & w.active[:, 1:]
        predicted = next_speed(torch.from_numpy(w.speed_mps[:, :-1]), torch.from_numpy(w.action[:, 1:] - 1.0))
        assert np.allclose(predicted.numpy()[flying], w.speed_mps[:, 1:][flying], atol=1e-4)
        # The stage's report: overridden exactly where the applied code differs from the policy's.
        decided = np.concatenate([w.active[:, :1], w.active[:, :-1]], axis=1)
        assert np.array_equal(w.overridden & decided, (w.action != w.nominal_action) & decided)
        assert (w.nominal_action == 1).all()  # hold speed
        assert "cbf.min_barrier" in w.diagnostics


def test_observed_partner_is_the_truth_a_step_earlier_without_degradation() -> None:
    report = trace(HoldSpeed(), [_cbf(0.0)], episodes=2, seed=4, scenario=QUICK, window_s=30, replays=False)
    assert report.incidents
    for incident in report.incidents:
        w = incident.window
        for a, b in ((0, 1), (1, 0)):
            seen = ~np.isnan(w.observed_partner[a, 1:, 0])
            true_rel = w.position_m[b, :-1] - w.position_m[a, :-1]  # at the decision time
            assert np.allclose(w.observed_partner[a, 1:, :2][seen], true_rel[seen], atol=1e-2)
            assert np.allclose(w.observed_speed_mps[a, 1:][w.active[a, :-1]], w.speed_mps[a, :-1][w.active[a, :-1]],
                               atol=1e-4)


def test_exempting_everyone_always_is_the_unfiltered_run() -> None:
    base = UASSepTorchEnv(num_envs=3, scenario=QUICK)
    everyone = torch.ones(3, base.n_flights, dtype=torch.bool)
    exemption = FilterExemption("cbf", everyone, torch.zeros(3), torch.full((3,), 1e9))
    env = TransformedEnv(base, Compose(exemption, _threat()(), _cbf()()))
    exempt, _ = run_episodes(env, base, HoldSpeed(), [4, 5, 6])
    unfiltered = evaluate(HoldSpeed(), episodes=3, seed=4, transforms=[_threat()], scenario=QUICK, progress=False)
    filtered = evaluate(HoldSpeed(), episodes=3, seed=4, transforms=[_threat(), _cbf()], scenario=QUICK,
                        progress=False)
    for ours, theirs in zip(exempt, unfiltered.episodes, strict=True):
        assert (ours.nmac_count, ours.mean_min_separation_m, ours.speed_changes) == \
            (theirs.nmac_count, theirs.mean_min_separation_m, theirs.speed_changes)
    assert [e.nmac_count for e in filtered.episodes] != [e.nmac_count for e in unfiltered.episodes]


def test_replays_are_exact_before_the_exemption(hold_under_cbf) -> None:  # type: ignore[no-untyped-def]
    outcomes = [r for i in hold_under_cbf.incidents for r in i.replays.values()]
    assert outcomes and not any(r.diverged for r in outcomes)
    assert {r.replay.kind for r in outcomes} == {"both_nominal", "first_exempt", "second_exempt"}
    assert set(hold_under_cbf.prevented()) == {"both_nominal", "first_exempt", "second_exempt"}


def test_a_non_deterministic_policy_is_caught() -> None:
    report = trace(RandomPolicy(seed=1, probabilities=(0.1, 0.3, 0.6)), [_threat(), _cbf()], episodes=1, seed=4,
                   scenario=QUICK, window_s=40, replay_s=5)
    outcomes = [r for i in report.incidents for r in i.replays.values()]
    assert outcomes and any(r.diverged for r in outcomes)


def test_minimal_two_aircraft_reproduction_of_the_lockstep() -> None:
    """Two aircraft, a 135-degree crossing, the shipped PPO, no degradation and Algorithm 1 at
    R_max = 0 (the truth): unfiltered, the policy passes at 142 m; filtered, both aircraft's
    accelerations are vetoed, both sit at the 7.5 m/s floor, the condition turns infeasible
    and the pair collides. Exempting the pair (or its second aircraft) for the last 30 s
    prevents it; the predictive filter and its right-of-way variant keep the pair apart."""
    scenario = _pair()
    policy = make_policy("ppo", ObservationLayout(), seed=0)
    unfiltered = evaluate(policy, episodes=1, seed=0, scenario=scenario, progress=False).episodes[0]
    assert unfiltered.nmac_count == 0 and unfiltered.mean_min_separation_m > 120.0
    report = trace(policy, [lambda: StageTransform(make_filter("action", 0.0))], episodes=1, seed=0,
                   scenario=scenario, window_s=60, replay_s=30)
    (incident,) = report.incidents
    c = incident.classification
    assert (c.geometry, c.involvement, c.at_floor) == ("crossing", "lockstep", True)
    assert abs(c.crossing_angle_deg - 135.0) < 1.0
    w = incident.window
    vetoed = w.overridden & (w.nominal_action == 2)
    assert vetoed[0].any() and vetoed[1].any() and w.infeasible.any()
    assert report.tally.vetoed_accelerations == report.tally.overrides  # every override vetoed "accelerate"
    assert incident.replays["both_nominal"].prevented and incident.replays["second_exempt"].prevented
    for name in ("predictive", "predictive_row"):
        guarded = evaluate(policy, episodes=1, seed=0, scenario=scenario, progress=False,
                           transforms=[lambda n=name: StageTransform(make_filter(n, 0.0))]).episodes[0]
        assert guarded.nmac_count == 0, name


def _window(headings: list[tuple[float, float]], nominal=None, action=None, overridden=None,  # type: ignore[no-untyped-def]
            infeasible=None) -> EncounterWindow:
    t = len(headings)
    h = np.array(headings, dtype=float).T
    codes = np.ones((2, t), dtype=int)
    flags = np.zeros((2, t), dtype=bool)
    return EncounterWindow(
        seed=0, aircraft=(0, 1), onset_s=float(t), time_s=np.arange(1.0, t + 1), position_m=np.zeros((2, t, 2)),
        speed_mps=np.full((2, t), 20.0), heading_rad=h, active=np.ones((2, t), dtype=bool),
        nominal_action=codes if nominal is None else np.array(nominal),
        action=codes if action is None else np.array(action),
        overridden=flags if overridden is None else np.array(overridden, dtype=bool),
        infeasible=flags if infeasible is None else np.array(infeasible, dtype=bool),
        observed_speed_mps=np.full((2, t), 20.0), observed_partner=np.full((2, t, 5), np.nan))


@pytest.mark.parametrize(("headings", "geometry"), [
    ([(0.0, math.pi / 2)] * 3, "crossing"), ([(0.0, 3 * math.pi / 4)] * 3, "crossing"),
    ([(0.0, 0.05)] * 3, "in-trail"), ([(0.0, math.pi / 4), (0.0, 0.1), (0.0, 0.0)], "merge"),
    ([(0.0, math.pi)] * 3, "head-on"), ([(3.1, -3.1)] * 3, "in-trail"),
])
def test_geometry_classes(headings: list[tuple[float, float]], geometry: str) -> None:
    assert classify(_window(headings), has_filter=False).geometry == geometry


def test_involvement_classes() -> None:
    h = [(0.0, math.pi / 2)] * 3
    none = classify(_window(h), has_filter=True)
    assert none.involvement == "none" and math.isnan(none.first_override_s)
    assert classify(_window(h), has_filter=False).involvement == "no filter"
    vetoed = classify(_window(h, nominal=[[2, 2, 2], [1, 1, 1]], action=[[1, 1, 2], [1, 1, 1]],
                              overridden=[[1, 1, 0], [0, 0, 0]]), has_filter=True)
    assert vetoed.involvement == "vetoed" and vetoed.overrides == (2, 0) and vetoed.first_override_s == 3.0
    lockstep = classify(_window(h, nominal=[[2, 2, 2], [2, 1, 1]], action=[[1, 2, 2], [0, 1, 1]],
                                overridden=[[1, 0, 0], [1, 0, 0]]), has_filter=True)
    assert lockstep.involvement == "lockstep"
    infeasible = classify(_window(h, infeasible=[[0, 0, 1], [0, 0, 0]]), has_filter=True)
    assert infeasible.involvement == "infeasible"


def test_trace_command(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    from uas_sep_env.apps.cli import main

    scenario = tmp_path / "quick.json"
    scenario.write_text(json.dumps(QUICK.to_dict()))
    out = tmp_path / "trace.json"
    rc = main(["trace", "--policy", "hold", "--scenario", str(scenario), "--degradation-r", "0.3",
               "--filter", "action", "--r-max", "0.3", "--episodes", "2", "--seed", "4", "--window-s", "20",
               "--replay-s", "10", "--json", str(out), "--windows"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "crossing" in text and "replay both_nominal (last 10 s)" in text
    data = json.loads(out.read_text())
    assert data["nmacs"] == len(data["incidents"]) > 0 and "window" in data["incidents"][0]
    assert main(["trace", "--policy", "hold", "--window-s", "20", "--replay-s", "20"]) == 2
    assert "--replay-s" in capsys.readouterr().err
