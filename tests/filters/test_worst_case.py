"""Worst-case state over U(o, R_max): hand-worked closed forms and optimality properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from filter_cases import (
    CROSSING,
    HEAD_ON,
    IN_TRAIL,
    LAYOUT2,
    MERGING,
    dense_pairs,
    dense_worst_case,
    random_rows,
    rows,
)
from hypothesis import given, settings
from hypothesis import strategies as st

from uas_sep_env.filters import WorstCaseObservationFilter
from uas_sep_env.filters.barrier import barrier, heading_vector
from uas_sep_env.filters.worst_case import pairwise_worst_case, worst_case_observation, worst_case_state

L = LAYOUT2
# R_max = 0.5: delta_p = 30 m per aircraft (the relative box half-width is 2 delta_p = 60 m),
# delta_v = 1 m/s; alpha = 5 s, D = 100 m.
OVERSHOOT = ((20.0, 0.0, 5000.0, 0.0), [(40.0, -300.0, 20.0, math.pi / 2)])


def solve(geometry, solver: str) -> tuple[list[float], float, float, float]:
    state = worst_case_state(L, rows(L, [geometry]), 0.5, solver=solver)
    return (state.r[0, 0].tolist(), state.own_speed[0].item(), state.speed[0, 0].item(),
            state.min_barrier[0].item())


@pytest.mark.parametrize("solver", ["paper", "exact"])
def test_head_on(solver: str) -> None:
    # r~ = (-400, 0): r* = r~ - 60 sign(r~) = (-340, 0) (sign(0) = 0); r*.d_i = -340 ->
    # v*_i = 21; d_j = (-1, 0): r*.d_j = 340 -> v*_j = 21. v_rel = (42, 0), r.v = -14280,
    # h = 115600 - 10000 - 71400 = 34200. Exact: the box [-460, -340] x [-60, 60] is clipped
    # at -340 (the free minimiser -alpha w / 2 = -105 lies outside), same answer.
    r, own, intruder, h = solve(HEAD_ON, solver)
    assert r == pytest.approx([-340.0, 0.0], abs=1e-9)
    assert (own, intruder, h) == pytest.approx((21.0, 21.0, 34_200.0))


@pytest.mark.parametrize("solver", ["paper", "exact"])
def test_crossing(solver: str) -> None:
    # r~ = (-300, 300) -> r* = (-240, 240); v*_i = 20 + 1 (r*.d_i = -240 < 0), v*_j = 21
    # (r*.d_j = 240 > 0). v_rel = (21, -21), r.v = -10080, h = 115200 - 10000 - 50400 = 54800.
    r, own, intruder, h = solve(CROSSING, solver)
    assert r == pytest.approx([-240.0, 240.0])
    assert (own, intruder, h) == pytest.approx((21.0, 21.0, 54_800.0))


@pytest.mark.parametrize("solver", ["paper", "exact"])
def test_in_trail(solver: str) -> None:
    # r~ = (-200, 0) -> r* = (-140, 0); v*_i = 31; d_j = (1, 0), r*.d_j = -140 -> v*_j = 19
    # (the leader slows). v_rel = (12, 0), r.v = -1680, h = 19600 - 10000 - 8400 = 1200.
    r, own, intruder, h = solve(IN_TRAIL, solver)
    assert r == pytest.approx([-140.0, 0.0], abs=1e-9)
    assert (own, intruder, h) == pytest.approx((31.0, 19.0, 1200.0))


@pytest.mark.parametrize("solver", ["paper", "exact"])
def test_merging(solver: str) -> None:
    # r~ = (-150, -150) -> r* = (-90, -90); v*_i = 21. r*.d_j = 0 (the intruder flies across
    # the line of sight), so h does not depend on v_j:
    # h = 16200 - 10000 + 5 (-90 * 21) = -3250 -- a worst case already violating h >= 0.
    r, own, _, h = solve(MERGING, solver)
    assert r == pytest.approx([-90.0, -90.0])
    assert (own, h) == pytest.approx((21.0, -3250.0))


def test_paper_overshoots_where_exact_does_not() -> None:
    # r~ = (-40, 300), |r~_x| = 40 < 2 delta_p = 60.
    # Paper: r* = (-40 + 60, 300 - 60) = (20, 240) (jumps past 0 on x); r*.d_i = 20 > 0 ->
    # v*_i = 19; r*.d_j = 240 -> v*_j = 21; v_rel = (19, -21), r.v = 380 - 5040 = -4660,
    # h = 58000 - 10000 - 23300 = 24700.
    r, own, intruder, h = solve(OVERSHOOT, "paper")
    assert r == pytest.approx([20.0, 240.0])
    assert (own, intruder, h) == pytest.approx((19.0, 21.0, 24_700.0))
    # Exact: per speed corner h = sum_a r_a^2 + alpha w_a r_a - D^2, w = (v_i, -v_j).
    # x: free minimiser -2.5 v_i inside [-100, 20] -> contributes -6.25 v_i^2, best v_i = 21:
    #    r_x = -52.5, -2756.25. y: free minimiser 2.5 v_j < 240 -> clipped to 240:
    #    57600 - 1200 v_j, best v_j = 21: 32400. h = -2756.25 + 32400 - 10000 = 19643.75.
    r, own, intruder, h = solve(OVERSHOOT, "exact")
    assert r == pytest.approx([-52.5, 240.0])
    assert (own, intruder, h) == pytest.approx((21.0, 21.0, 19_643.75))


def test_own_speed_against_most_critical_intruder() -> None:
    # Slot 0: crossing (pair worst case 54800); slot 1: in-trail (1200, v*_i = 31, needs the
    # own speed up). The row's own speed is slot 1's; slot 0 is then evaluated at v_i = 31:
    # v_rel = (31, -21), r.v = -240 * 31 - 240 * 21 = -12480, h = 105200 - 62400 = 42800.
    both = rows(L, [((30.0, 0.0, 5000.0, 0.0), [CROSSING[1][0], IN_TRAIL[1][0]])])
    for solver in ("paper", "exact"):
        state = worst_case_state(L, both, 0.5, solver=solver)
        assert state.critical[0].item() == 1
        assert state.own_speed[0].item() == pytest.approx(31.0)
        assert state.barrier[0].tolist() == pytest.approx([
            (240**2 * 2 - 100**2) + 5 * (-240 * 31 - 240 * 21), 1200.0])
        assert state.min_barrier[0].item() == pytest.approx(1200.0)


def _sample_h(pairs, r_max: float, count: int, rng: np.random.Generator,
              own_shared: bool) -> torch.Tensor:
    """h at ``count`` random states of U(o, R_max) (corners included), ``(count, ..., N, K)``;
    ``own_shared`` draws one own speed per row (a state of the joint set) instead of per pair."""
    shape = pairs.speed.shape
    dp, dv = 2 * r_max * 60.0, r_max * 2.0
    u = torch.as_tensor(rng.uniform(-1, 1, (count, *shape, 4)))
    u[: count // 4] = u[: count // 4].sign()  # box corners
    r = pairs.r + dp * u[..., 0:2]
    own_u = u[..., 0:1, 2].expand(u.shape[:-1]) if own_shared else u[..., 2]
    own = pairs.own_speed.unsqueeze(-1) + dv * own_u
    intruder = pairs.speed + dv * u[..., 3]
    v_rel = own.unsqueeze(-1) * heading_vector(pairs.own_heading).unsqueeze(-2) \
        - intruder.unsqueeze(-1) * heading_vector(pairs.heading)
    return barrier(r, v_rel, 5.0)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), r_max=st.floats(0.0, 1.0))
def test_exact_is_below_every_sampled_state_and_the_paper_form(seed: int, r_max: float) -> None:
    o = random_rows(seed)
    pairs = dense_pairs(L, o)
    exact = dense_worst_case(pairwise_worst_case(L, o, r_max, solver="exact"))
    paper = dense_worst_case(pairwise_worst_case(L, o, r_max, solver="paper"))
    tol = 1e-7 * (1.0 + exact.barrier.abs().where(pairs.valid, 0.0))  # inf outside valid
    samples = _sample_h(pairs, r_max, 64, np.random.default_rng(seed), own_shared=False)
    valid = pairs.valid
    assert (exact.barrier[valid] <= samples[:, valid].min(0).values + tol[valid]).all()
    assert (exact.barrier[valid] <= paper.barrier[valid] + tol[valid]).all()
    # Both minimisers are states of U: |r* - r~| <= 2 delta_p, |v* - v~| <= delta_v.
    for sol in (exact, paper):
        assert ((sol.r - pairs.r).abs()[valid] <= 2 * r_max * 60.0 + 1e-9).all()
        own_error = (sol.own_speed - pairs.own_speed.unsqueeze(-1)).abs()  # per pair
        assert (own_error[valid] <= 2 * r_max + 1e-9).all()
        assert ((sol.speed - pairs.speed).abs()[valid] <= 2 * r_max + 1e-9).all()


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), r_max=st.floats(0.0, 1.0),
       solver=st.sampled_from(["paper", "exact"]))
def test_assembled_state_attains_the_row_minimum(seed: int, r_max: float, solver: str) -> None:
    o = random_rows(seed)
    pairs = dense_pairs(L, o)
    per_pair = dense_worst_case(pairwise_worst_case(L, o, r_max, solver=solver))
    state = worst_case_state(L, o, r_max, solver=solver)
    # The critical pair keeps its minimum; the others can only go up with the shared v*_i.
    pair_min = per_pair.barrier.min(-1).values
    assert torch.allclose(state.min_barrier, pair_min, rtol=1e-9, atol=1e-7)
    v = pairs.valid
    assert (state.barrier[v] >= per_pair.barrier[v] - 1e-7 * (1 + per_pair.barrier[v].abs())).all()
    if solver == "exact":  # min over the joint set U of min_k h_k, sampled with one v_i per row
        samples = _sample_h(pairs, r_max, 64, np.random.default_rng(seed), own_shared=True)
        sampled = samples.masked_fill(~pairs.valid, math.inf).min(-1).values.min(0).values
        seen = pairs.valid.any(-1)
        assert (state.min_barrier[seen] <= sampled[seen] + 1e-7 * (1 + sampled[seen].abs())).all()


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31), solver=st.sampled_from(["paper", "exact"]))
def test_R_max_zero_is_identity(seed: int, solver: str) -> None:
    o = random_rows(seed)
    assert torch.equal(worst_case_observation(L, o, 0.0, solver=solver), o)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31), r_max=st.floats(0.0, 1.0),
       solver=st.sampled_from(["paper", "exact"]))
def test_corrected_observation_keeps_exact_features_and_zeros(seed: int, r_max: float,
                                                              solver: str) -> None:
    o = random_rows(seed)
    out = worst_case_observation(L, o, r_max, solver=solver)
    pairs = dense_pairs(L, o)
    for name in ("heading", "distance_to_goal", "previous_action"):
        c = L.own_index(name)
        assert torch.equal(out[..., c], o[..., c])
    for k in range(L.num_intruders):
        for name in ("heading", "valid"):
            c = L.intruder_column(k, name)
            assert torch.equal(out[..., c], o[..., c])
    assert (out[~pairs.active] == 0).all()
    assert (L.split(out)[1][~pairs.valid] == 0).all()


def test_per_row_R_max() -> None:
    o = torch.stack([rows(L, [CROSSING])] * 2)
    state = worst_case_state(L, o, torch.tensor([0.0, 0.5], dtype=torch.float64))
    # Row 0 is the observation itself: h = 110000 (see test_barrier); row 1 the worst case.
    assert state.min_barrier[:, 0].tolist() == pytest.approx([110_000.0, 54_800.0])


def test_observation_filter_object() -> None:
    f = WorstCaseObservationFilter(0.5, layout=L)
    o = rows(L, [CROSSING], dtype=torch.float32).numpy()
    out = f.filter(o)
    assert isinstance(out, np.ndarray) and out.dtype == np.float32
    assert out[0, L.intruder_column(0, "rel_east")] == pytest.approx(240.0)
    assert f.margins() == (60.0, 1.0)
    with pytest.raises(ValueError, match="shape"):
        f.filter(np.zeros((2, L.size - 1)))


@pytest.mark.parametrize(("kwargs", "error"), [
    ({"R_max": -0.5}, ValueError), ({"R_max": 2.0}, ValueError), ({"R_max": None}, TypeError),
    ({"R_max": 0.5, "alpha_s": -1.0}, ValueError), ({"R_max": 0.5, "alpha_s": 0}, ValueError),
    ({"R_max": 0.5, "solver": "newton"}, ValueError),
    ({"R_max": 0.5, "bounds": {"kappa_pos_m": -60.0}}, ValueError),
    ({"R_max": 0.5, "bounds": {"kappa_typo": 1.0}}, TypeError),
    ({"R_max": 0.5, "bounds": 60.0}, TypeError),
    ({"R_max": torch.ones(2, 2) * 0.5}, ValueError),
])
def test_bad_parameters(kwargs: dict, error: type) -> None:
    with pytest.raises(error):
        WorstCaseObservationFilter(**kwargs)
