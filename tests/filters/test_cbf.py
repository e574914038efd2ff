"""DT-CBF action filter: hand-worked decisions, tie-breaking, properties against a plain
reference implementation, and a closed loop that keeps separation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from filter_cases import CROSSING, HEAD_ON, IN_TRAIL, LAYOUT2, MERGING, dense_pairs, random_rows, rows
from hypothesis import given, settings
from hypothesis import strategies as st

from uas_sep_env.filters import CBFSafetyFilter, cbf_filter, worst_case_state
from uas_sep_env.filters.cbf import select_action

L = LAYOUT2
DECEL, HOLD, ACCEL = 0, 1, 2


def decide(geometry, nominal: int, r_max: float = 0.0):
    return cbf_filter(L, rows(L, [geometry]), torch.tensor([nominal]), r_max)


def h(r: float, v: float) -> float:
    """1-D barrier for a pair on one line (alpha = 5 s, D = 100 m)."""
    return r * r - 100.0**2 + 5.0 * r * v


def test_head_on_is_infeasible_and_decelerates() -> None:
    # R_max = 0: s* = truth. r = -400, v_rel = 40: h_k = 70000, (1 - gamma) h_k = 56000.
    h_k = h(-400.0, 40.0)
    assert h_k == pytest.approx(70_000.0)
    # hold: v_rel = 40, r' = -360: h = 129600 - 10000 - 72000 = 47600 -> slack -8400.
    # decel: v_i' = 17.43, v_rel = 37.43, r' = -362.57 -> slack -2397.97 (least violating).
    # accel: v_i' = 22.57, v_rel = 42.57, r' = -357.43 -> slack -14322.77.
    expected = [h(-400.0 + 37.43, 37.43) - 0.8 * h_k, h(-360.0, 40.0) - 0.8 * h_k,
                h(-400.0 + 42.57, 42.57) - 0.8 * h_k]
    assert expected == pytest.approx([-2397.9706, -8400.0, -14322.7706], abs=1e-3)
    d = decide(HEAD_ON, HOLD)
    assert d.slack[0].tolist() == pytest.approx(expected, abs=1e-6)
    assert (d.action.item(), d.infeasible.item(), d.overridden.item()) == (DECEL, True, True)
    assert d.min_barrier.item() == pytest.approx(70_000.0)


def test_in_trail_overrides_acceleration_to_hold() -> None:
    # r = -200, v_rel = 10: h_k = 20000, (1 - gamma) h_k = 16000.
    # hold: r' = -190: h = 36100 - 10000 - 9500 = 16600 -> slack 600 (safe).
    # accel: v_rel = 12.57, r' = -187.43: h = 13350.03 -> slack -2649.97 (unsafe).
    # decel: v_rel = 7.43, r' = -192.57: h = 19929.23 -> slack 3929.23 (safe).
    expected = [h(-192.57, 7.43) - 16_000.0, h(-190.0, 10.0) - 16_000.0,
                h(-187.43, 12.57) - 16_000.0]
    assert expected == pytest.approx([3929.2294, 600.0, -2649.9706], abs=1e-3)
    d = decide(IN_TRAIL, ACCEL)
    assert d.slack[0].tolist() == pytest.approx(expected, abs=1e-6)
    # The closest safe action to accelerate is hold, not the safer decelerate.
    assert (d.action.item(), d.overridden.item(), d.infeasible.item()) == (HOLD, True, False)
    for nominal in (DECEL, HOLD):  # safe nominal actions are kept
        d = decide(IN_TRAIL, nominal)
        assert (d.action.item(), d.overridden.item()) == (nominal, False)


def test_crossing_near_vetoes_acceleration_far_keeps_everything() -> None:
    # Crossing at (300, -300): h_k = 110000, 0.8 h_k = 88000; hold: r' = (-280, 280),
    # v_rel = (20, -20): h = 156800 - 10000 - 56000 = 90800 -> slack 2800; accelerating closes
    # the crossing faster and is vetoed (hold is the closest safe action).
    d = decide(CROSSING, ACCEL)
    assert d.slack[0, HOLD].item() == pytest.approx(2800.0)
    assert d.slack[0, ACCEL].item() < 0 < d.slack[0, DECEL].item()
    assert (d.action.item(), d.overridden.item()) == (HOLD, True)
    # Twice as far, (600, -600): h_k = 720000 - 10000 - 120000 = 590000, 0.8 h_k = 472000;
    # hold: r' = (-580, 580): 672800 - 10000 - 116000 = 546800 -> slack 74800; all safe.
    far = ((20.0, 0.0, 5000.0, 0.0), [(600.0, -600.0, 20.0, math.pi / 2)])
    for nominal in (DECEL, HOLD, ACCEL):
        d = decide(far, nominal)
        assert (d.action.item(), d.overridden.item()) == (nominal, False)
        assert d.slack[0, HOLD].item() == pytest.approx(74_800.0)
        assert (d.slack[0] > 0).all()


def test_merging_holds_too_long_and_decelerates() -> None:
    # r = (-150, -150), v_rel = (20 - 10 sqrt2, 10 sqrt2) = (5.858, 14.142): h_k = 20000,
    # (1 - gamma) h_k = 16000. With v_i' = 20 + dv: v' = (v_i' - 14.142, 14.142), r' = r + v'.
    # hold: r' = (-144.142, -135.858), |r'|^2 = 39234.3, r'.v' = -2765.7 -> h = 15405.8,
    #       slack -594.2 (unsafe); decel (v_i' = 17.43): r' = (-146.712, -135.858),
    #       |r'|^2 = 39981.8, r'.v' = -2403.7 -> h = 17963.3, slack +1963.3 (safe).
    s2 = 10.0 * math.sqrt(2.0)

    def h_next(v_own: float) -> float:
        vx, vy = v_own - s2, s2
        rx, ry = -150.0 + vx, -150.0 + vy
        return rx * rx + ry * ry - 1e4 + 5.0 * (rx * vx + ry * vy)

    expected = [h_next(17.43) - 16_000.0, h_next(20.0) - 16_000.0, h_next(22.57) - 16_000.0]
    assert expected[:2] == pytest.approx([1963.3, -594.2], abs=0.1)
    d = decide(MERGING, HOLD)
    assert d.slack[0].tolist() == pytest.approx(expected, abs=1e-6)
    assert (d.action.item(), d.overridden.item(), d.infeasible.item()) == (DECEL, True, False)


def test_uncertainty_makes_the_filter_stricter() -> None:
    # In-trail at R_max = 0.5: s* has r = -140, v_rel = 31 - 19 = 12, h_k = 1200 (see
    # test_worst_case); (1 - gamma) h_k = 960. hold: r' = -128: 16384 - 10000 - 7680 = -1296;
    # decel: v_i' = 28.43, v_rel = 9.43, r' = -130.57: 17048.52 - 10000 - 6156.38 = 892.15,
    # slack -67.85: no action is safe.
    expected_decel = h(-140.0 + 9.43, 9.43) - 960.0
    d = decide(IN_TRAIL, HOLD, r_max=0.5)
    assert d.slack[0, DECEL].item() == pytest.approx(expected_decel)
    assert d.slack[0, HOLD].item() == pytest.approx(h(-128.0, 12.0) - 960.0)
    assert (d.action.item(), d.infeasible.item()) == (DECEL, True)  # least violating


def test_tie_breaking() -> None:
    active = torch.ones(1, dtype=torch.bool)

    def pick(slack: list[float], nominal: int) -> tuple[int, bool]:
        a, infeasible = select_action(torch.tensor([slack]), torch.tensor([nominal]), active)
        return a.item(), infeasible.item()

    assert pick([5.0, -1.0, 7.0], HOLD) == (ACCEL, False)   # equally close: larger slack
    assert pick([5.0, -1.0, 5.0], HOLD) == (DECEL, False)   # then decelerate
    assert pick([5.0, 9.0, 1.0], ACCEL) == (ACCEL, False)   # safe nominal kept
    assert pick([5.0, 9.0, -1.0], ACCEL) == (HOLD, False)   # closest safe, not the safest
    assert pick([-3.0, -1.0, -1.0], DECEL) == (HOLD, True)  # infeasible: least violating,
    assert pick([-1.0, -2.0, -1.0], HOLD) == (DECEL, True)  # ties: closest, then decelerate
    a, infeasible = select_action(torch.tensor([[-1.0, -1.0, -1.0]]), torch.tensor([ACCEL]),
                                  torch.zeros(1, dtype=torch.bool))
    assert (a.item(), infeasible.item()) == (ACCEL, False)  # inactive: nominal, not counted


def reference_slack(observation: torch.Tensor, state, alpha: float, gamma: float) -> np.ndarray:
    """Plain-loop DT-CBF slack at the worst-case state, ``(B, N, 3, K)``, nan where invalid."""
    p = dense_pairs(L, observation)
    b, n, k = p.valid.shape
    out = np.full((b, n, 3, k), np.nan)
    for bi in range(b):
        for i in range(n):
            di = np.array([math.cos(p.own_heading[bi, i]), math.sin(p.own_heading[bi, i])])
            vi = float(state.own_speed[bi, i])
            for j in range(k):
                if not p.valid[bi, i, j]:
                    continue
                dj = np.array([math.cos(p.heading[bi, i, j]), math.sin(p.heading[bi, i, j])])
                vj = float(state.speed[bi, i, j])
                r = state.r[bi, i, j].numpy()
                v = vi * di - vj * dj
                h_k = r @ r - 1e4 + alpha * r @ v
                for code, a in enumerate((-1, 0, 1)):
                    v_next = min(max(vi + 2.57 * a, 7.5), 36.0) * di - vj * dj
                    r_next = r + 1.0 * v_next
                    out[bi, i, code, j] = (r_next @ r_next - 1e4 + alpha * r_next @ v_next
                                           - (1 - gamma) * h_k)
    return out


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), r_max=st.floats(0.0, 1.0),
       gamma=st.floats(0.01, 0.99), solver=st.sampled_from(["paper", "exact"]),
       nominal_seed=st.integers(0, 2**31))
def test_filtered_action_satisfies_every_intruder_when_possible(
        seed: int, r_max: float, gamma: float, solver: str, nominal_seed: int) -> None:
    o = random_rows(seed)
    # Pull intruders close so that unsafe actions are common.
    _, slots = L.split(o)
    slots[..., 0:2] *= 0.4
    nominal = torch.as_tensor(np.random.default_rng(nominal_seed).integers(0, 3, o.shape[:-1]))
    decision = cbf_filter(L, o, nominal, r_max, gamma=gamma, solver=solver)
    state = worst_case_state(L, o, r_max, solver=solver)
    worst = np.nan_to_num(reference_slack(o, state, 5.0, gamma), nan=np.inf).min(-1)  # (B, N, 3)
    scale = 1e-7 * (1.0 + np.abs(np.where(np.isfinite(worst), worst, 0.0)).max())
    active_mask = dense_pairs(L, o).active
    active = active_mask.numpy()
    for index in zip(*np.nonzero(active), strict=True):
        slack, a, a_nom = worst[index], int(decision.action[index]), int(nominal[index])
        if np.any(np.abs(slack) < scale):  # too close to the boundary to judge
            continue
        safe = slack >= 0
        if safe.any():
            assert safe[a], "filtered action violates the DT-CBF condition"
            nearest = min(abs(c - a_nom) for c in np.nonzero(safe)[0])
            assert abs(a - a_nom) == nearest
            if safe[a_nom]:
                assert a == a_nom and not bool(decision.overridden[index])
            assert not bool(decision.infeasible[index])
        else:
            assert bool(decision.infeasible[index])
            assert slack[a] == pytest.approx(slack.max())
    assert not decision.overridden[~active_mask].any()
    assert torch.equal(decision.action[~active_mask], nominal[~active_mask])


def test_closed_loop_keeps_separation_in_trail() -> None:
    # A fast follower (30 m/s) 400 m behind a 15 m/s leader, policy always accelerates; the
    # filter at R_max = 0 must keep the pair out of the 100 m disc.
    cbf = CBFSafetyFilter(R_max=0.0, layout=L)
    own, leader, gap = 30.0, 15.0, 400.0
    closest = gap
    for _ in range(200):
        obs = rows(L, [((own, 0.0, 5000.0, 0.0), [(gap, 0.0, leader, 0.0)])])
        action, report = cbf.filter(obs, torch.tensor([ACCEL]))
        own = min(max(own + 2.57 * (int(action) - 1), 7.5), 36.0)
        gap += (leader - own) * 1.0
        closest = min(closest, gap)
        assert not report.infeasible.any()
    assert closest >= 100.0


def test_filter_object_numpy_and_per_row_parameters() -> None:
    o = torch.stack([rows(L, [IN_TRAIL]), rows(L, [IN_TRAIL])]).numpy()
    cbf = CBFSafetyFilter(R_max=np.array([0.0, 0.5]), gamma=torch.tensor([0.2, 0.2]), layout=L)
    action, report = cbf.filter(o, np.array([[ACCEL], [HOLD]]))
    assert isinstance(action, np.ndarray) and action.tolist() == [[HOLD], [DECEL]]
    assert report.overridden.tolist() == [[True], [True]]
    assert report.infeasible.tolist() == [[False], [True]]
    assert report.decisions == 2


@pytest.mark.parametrize(("kwargs", "error"), [
    ({"R_max": 0.5, "gamma": 0.0}, ValueError), ({"R_max": 0.5, "gamma": 1.0}, ValueError),
    ({"R_max": 0.5, "gamma": 1.5}, ValueError), ({"R_max": 0.5, "alpha_s": -5.0}, ValueError),
    ({"R_max": 1.01}, ValueError), ({"R_max": 0.5, "solver": "qp"}, ValueError),
    ({"R_max": 0.5, "layout": "8 slots"}, TypeError),
])
def test_bad_parameters(kwargs: dict, error: type) -> None:
    with pytest.raises(error):
        CBFSafetyFilter(**kwargs)


def test_bad_actions_and_observations() -> None:
    cbf = CBFSafetyFilter(0.5, layout=L)
    o = rows(L, [IN_TRAIL])
    with pytest.raises(TypeError):
        cbf.filter(o, torch.tensor([1.0]))
    with pytest.raises(ValueError):
        cbf.filter(o, torch.tensor([3]))
    with pytest.raises(ValueError):
        cbf.filter(o, torch.tensor([1, 1]))
    with pytest.raises(ValueError, match="shape"):
        cbf.filter(torch.zeros(1, L.size + 5), torch.tensor([1]))
    with pytest.raises(ValueError, match="active"):
        cbf.filter(o, torch.tensor([1]), active=np.ones(2, dtype=bool))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31), r_max=st.floats(0.0, 1.0), gamma=st.floats(0.01, 0.99),
       solver=st.sampled_from(["paper", "exact"]))
def test_expanded_slack_equals_direct_prediction(seed: int, r_max: float, gamma: float,
                                                  solver: str) -> None:
    # cbf_slack expands h at the predicted state as c0 + c1 Delta + c2 Delta^2; compare with
    # barrier() evaluated directly at r' = r* + dt v', v' (predicted_barrier).
    from uas_sep_env.filters.cbf import cbf_slack, predicted_barrier

    o = random_rows(seed)
    state = worst_case_state(L, o, r_max, solver=solver)
    direct = predicted_barrier(state, 5.0) - (1 - gamma) * state.barrier.unsqueeze(-2)
    direct = torch.nan_to_num(direct, nan=math.inf).amin(-1)
    expanded = cbf_slack(state, 5.0, gamma)
    finite = torch.isfinite(direct)
    assert torch.equal(finite, torch.isfinite(expanded))
    assert torch.allclose(expanded[finite], direct[finite], rtol=1e-9, atol=1e-6)
