"""The predictive filter's math against a direct simulation, the right-of-way rule, hand-built
geometries, and closed-loop encounters against constant-velocity intruders."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from filter_cases import CROSSING, HEAD_ON, IN_TRAIL, LAYOUT2, random_rows, rows
from hypothesis import given, settings
from hypothesis import strategies as st

from uas_sep_env.filters.pairs import read_pairs
from uas_sep_env.filters.predictive import closest_approach, give_way, predictive_slack
from uas_sep_env.filters.worst_case import worst_case_state
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.simulator.dynamics import next_speed
from uas_sep_env.stages import PredictiveSafetyFilter, RightOfWayPredictiveFilter

L = LAYOUT2
DECEL, HOLD, ACCEL = 0, 1, 2


def brute_force(state, horizon: int) -> torch.Tensor:  # type: ignore[no-untyped-def]
    """``(3, 3, Q)`` closest approach of every (first, backup) plan, by stepping positions."""
    pairs = state.pairs
    out = torch.zeros(3, 3, pairs.row.shape[0], dtype=state.r_east.dtype)
    own = pairs.gather_row(state.row_speed)
    ci, si = torch.cos(pairs.own_heading), torch.sin(pairs.own_heading)
    cj, sj = torch.cos(pairs.heading), torch.sin(pairs.heading)
    for a in range(3):
        for b in range(3):
            rx, ry, v = state.r_east.clone(), state.r_north.clone(), own.clone()
            best = torch.full_like(rx, math.inf)
            for t in range(horizon):
                v = next_speed(v, torch.full_like(v, float((a if t == 0 else b) - 1)))
                rx = rx + v * ci - state.intruder_speed * cj
                ry = ry + v * si - state.intruder_speed * sj
                best = torch.minimum(best, torch.sqrt(rx * rx + ry * ry))
            out[a, b] = best
    return out


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), r_max=st.floats(0.0, 1.0), horizon=st.integers(1, 40))
def test_closest_approach_equals_a_direct_simulation(seed: int, r_max: float, horizon: int) -> None:
    state = worst_case_state(L, random_rows(seed), r_max)
    direct = brute_force(state, horizon)
    assert torch.allclose(closest_approach(state, horizon, backup="best"), direct.amax(1), rtol=1e-9, atol=1e-6)
    held = torch.stack([direct[a, a] for a in range(3)])
    assert torch.allclose(closest_approach(state, horizon, backup="hold_action"), held, rtol=1e-9, atol=1e-6)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31))
def test_slack_is_the_row_minimum_and_inf_without_intruders(seed: int) -> None:
    o = random_rows(seed)
    state = worst_case_state(L, o, 0.5)
    slack = predictive_slack(state, 20, d_safe_m=150.0)
    pairs = state.pairs
    per_pair = closest_approach(state, 20) - 150.0
    for r in range(pairs.num_rows):
        mine = pairs.row == r
        expected = per_pair[:, mine].amin(-1) if bool(mine.any()) else torch.full((3,), math.inf, dtype=o.dtype)
        assert torch.allclose(slack.reshape(-1, 3)[r], expected.to(slack.dtype))


def test_right_of_way_rules() -> None:
    head_on = read_pairs(L, rows(L, [HEAD_ON]))
    in_trail = read_pairs(L, rows(L, [IN_TRAIL]))  # the observer (30 m/s) follows the intruder
    assert give_way(head_on).tolist() == [True] and give_way(in_trail).tolist() == [True]
    # Intruder 300 m east and 300 m south flying north: on the observer's right -> give way.
    assert give_way(read_pairs(L, rows(L, [CROSSING]))).tolist() == [True]
    # Seen from the intruder (flying north), the observer is on its left: it stands on.
    mirror = ((20.0, math.pi / 2, 5000.0, 0.0), [(-300.0, 300.0, 20.0, 0.0)])
    assert give_way(read_pairs(L, rows(L, [mirror]))).tolist() == [False]
    leader = ((20.0, 0.0, 5000.0, 0.0), [(-200.0, 0.0, 30.0, 0.0)])  # the follower is behind
    assert give_way(read_pairs(L, rows(L, [leader]))).tolist() == [False]


def test_pairs_in_conflict_never_both_stand_on() -> None:
    """Of two aircraft on a collision course (closest point of approach ahead, under 150 m;
    at least 300 m apart) at a crossing angle, at least one gives way (nobody yielding is the failure that matters); at
    moderate angles (40-100 deg) exactly one does, so the right-of-way variant does not make
    both yield. (Near head-on, both may, as the rules of the air ask.)"""
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(20_000):
        p_i, p_j = rng.uniform(-600, 600, 2), rng.uniform(-600, 600, 2)
        h_i = rng.uniform(-math.pi, math.pi)
        angle = rng.uniform(math.radians(40), math.radians(140))
        h_j = h_i + rng.choice([-1, 1]) * angle
        v_i, v_j = 20.0 * np.array([math.cos(h_i), math.sin(h_i)]), 20.0 * np.array([math.cos(h_j), math.sin(h_j)])
        d, w = p_j - p_i, v_j - v_i
        t_cpa = -float(np.dot(d, w)) / float(np.dot(w, w))
        if t_cpa <= 0 or np.hypot(*(d + w * t_cpa)) > 150.0 or np.hypot(*d) < 300.0:
            continue  # no conflict to resolve, or already too close for rules of the road
        bearings = [math.atan2(*(q - p)[::-1]) - h for p, q, h in ((p_i, p_j, h_i), (p_j, p_i, h_j))]
        if any(abs(math.sin(b)) < math.sin(math.radians(12)) for b in bearings):  # dead ahead/astern
            continue
        own = lambda p, h, q, g: ((20.0, h, 5000.0, 0.0), [(q[0] - p[0], q[1] - p[1], 20.0, g)])  # noqa: E731
        ways = give_way(read_pairs(L, rows(L, [own(p_i, h_i, p_j, h_j), own(p_j, h_j, p_i, h_i)]))).tolist()
        assert sum(ways) >= 1, (p_i, p_j, h_i, h_j, ways)
        if angle <= math.radians(100):
            assert sum(ways) == 1, (p_i, p_j, h_i, h_j, ways)
        checked += 1
    assert checked > 200


def test_hand_built_crossing_certifies_passing_behind() -> None:
    # Own flies east at 20 m/s; an intruder 400 m ahead-left crosses southward at 20 m/s so
    # that both reach the crossing point together: holding conflicts; decelerating (to pass
    # behind) or accelerating (to pass in front) can keep 100 m.
    # With backup="hold_action" each code is held for the whole horizon.
    crossing = ((20.0, 0.0, 5000.0, 0.0), [(400.0, 400.0, 20.0, -math.pi / 2)])
    stage = PredictiveSafetyFilter(0.0, horizon_s=40, separation_m=100.0, backup="hold_action", layout=L)
    action, report = stage.filter(rows(L, [crossing], dtype=torch.float32), torch.tensor([HOLD]))
    slack = report.slack[0]
    assert slack[HOLD] < 0 and max(slack[DECEL], slack[ACCEL]) >= 0
    assert int(action[0]) in (DECEL, ACCEL) and bool(report.overridden[0])


def test_best_backup_vetoes_only_what_cannot_be_recovered() -> None:
    # Far from the crossing, holding for one second still leaves a backup that keeps 100 m,
    # so the default certificate lets the policy hold; close to it, it does not.
    far = ((20.0, 0.0, 5000.0, 0.0), [(400.0, 400.0, 20.0, -math.pi / 2)])
    near = ((20.0, 0.0, 5000.0, 0.0), [(140.0, 140.0, 20.0, -math.pi / 2)])
    stage = PredictiveSafetyFilter(0.0, horizon_s=40, separation_m=100.0, layout=L)
    action, report = stage.filter(rows(L, [far, near], dtype=torch.float32), torch.tensor([HOLD, HOLD]))
    assert report.slack[0][HOLD] >= 0 and not bool(report.overridden[0]) and int(action[0]) == HOLD
    assert report.slack[1][HOLD] < report.slack[0][HOLD]
    held = PredictiveSafetyFilter(0.0, horizon_s=40, separation_m=100.0, backup="hold_action", layout=L)
    _, held_report = held.filter(rows(L, [far], dtype=torch.float32), torch.tensor([HOLD]))
    assert (report.slack[0] >= held_report.slack[0] - 1e-3).all()  # the best backup only adds plans


def _fly_pair(stage: PredictiveSafetyFilter | None, nominal: int, steps: int = 120) -> float:
    """Own (east) against a constant-velocity intruder crossing at the same time; the policy
    always wants ``nominal``; returns the closest true separation."""
    layout = ObservationLayout(num_intruders=1)
    p_own, v_own = np.array([-600.0, 0.0]), 20.0
    p_int, v_int = np.array([0.0, 600.0]), 20.0
    closest = math.inf
    for _ in range(steps):
        rel = p_int - p_own
        obs = rows(layout, [((v_own, 0.0, 5000.0, 0.0), [(rel[0], rel[1], v_int, -math.pi / 2)])],
                   dtype=torch.float32)
        code = nominal
        if stage is not None:
            action, _ = stage.filter(obs, torch.tensor([nominal]))
            code = int(action[0])
        v_own = float(next_speed(torch.tensor(v_own), torch.tensor(float(code - 1))))
        p_own = p_own + np.array([v_own, 0.0])
        p_int = p_int + np.array([0.0, -v_int])
        closest = min(closest, float(np.hypot(*(p_int - p_own))))
    return closest


def test_closed_loop_keeps_the_margin_a_holding_policy_loses() -> None:
    assert _fly_pair(None, HOLD) < 50.0  # flying straight on collides
    stage = PredictiveSafetyFilter(0.0, horizon_s=40, separation_m=150.0, layout=ObservationLayout(num_intruders=1))
    assert _fly_pair(stage, HOLD) >= 140.0


def test_right_of_way_variant_constrains_only_the_give_way_side() -> None:
    stage = RightOfWayPredictiveFilter(0.0, horizon_s=30, separation_m=150.0, layout=L)
    mirror = ((20.0, math.pi / 2, 5000.0, 0.0), [(-300.0, 300.0, 20.0, 0.0)])  # stands on
    _, report = stage.filter(rows(L, [mirror], dtype=torch.float32), torch.tensor([HOLD]))
    assert torch.isinf(report.slack[0]).all() and not bool(report.overridden[0])
    assert stage.report_key == "predictive_row"


@pytest.mark.parametrize(("kwargs", "error"), [
    ({"R_max": 0.5, "horizon_s": 0}, ValueError), ({"R_max": 0.5, "horizon_s": 1.5}, TypeError),
    ({"R_max": 0.5, "separation_m": 0.0}, ValueError), ({"R_max": 0.5, "backup": "pray"}, ValueError),
    ({"R_max": 0.5, "fallback": "ignore"}, ValueError), ({"R_max": 1.5}, ValueError),
])
def test_bad_parameters(kwargs: dict, error: type) -> None:
    with pytest.raises(error):
        PredictiveSafetyFilter(**kwargs)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), r_max=st.floats(0.0, 1.0), nominal=st.integers(0, 2))
def test_filtered_action_is_certified_whenever_a_certified_code_exists(seed: int, r_max: float, nominal: int) -> None:
    o = random_rows(seed)
    stage = PredictiveSafetyFilter(r_max, horizon_s=20, separation_m=150.0, layout=L)
    wanted = torch.full(o.shape[:-1], nominal)
    action, report = stage.filter(o, wanted)
    slack, action, wanted = report.slack.reshape(-1, 3), action.reshape(-1), wanted.reshape(-1)
    chosen = slack.gather(1, action.reshape(-1, 1)).squeeze(1)
    feasible = (slack >= 0).any(1)
    assert (chosen[feasible] >= 0).all()
    nominal_ok = slack[:, nominal] >= 0
    assert (action[nominal_ok] == nominal).all()  # a certified nominal is never overridden
    assert (report.overridden.reshape(-1) == (action != wanted)).all()
    # Infeasible rows take the least-violating code.
    assert torch.equal(chosen[~feasible], slack[~feasible].amax(1))
