"""Worst case over U(o, R_max) with heading uncertainty kappa_psi and per-aircraft bounds
(issue 11): the exact solver really minimises the barrier over the set including headings
(below every sampled state, a dense heading grid and the paper form), both solvers return
states of the set, the per-aircraft form reduces to the uniform one, and kappa_psi = 0 is
the paper's set exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from filter_cases import CROSSING, HEAD_ON, LAYOUT2, MERGING, random_rows, rows
from hypothesis import example, given, settings
from hypothesis import strategies as st

from uas_sep_env.bounds import PAPER_BOUNDS, GNSSBounds
from uas_sep_env.filters.barrier import barrier_xy
from uas_sep_env.filters.worst_case import pairwise_worst_case, worst_case_observation, worst_case_state

L = LAYOUT2
KAPPA_PSI = 0.5
HEADING = GNSSBounds(kappa_pos_m=60.0, kappa_speed_mps=2.0, kappa_heading_rad=KAPPA_PSI)


def wrap(x: torch.Tensor) -> torch.Tensor:
    return torch.remainder(x + math.pi, 2 * math.pi) - math.pi


def h_of(rx, ry, vi, psi_i, vj, psi_j):  # type: ignore[no-untyped-def]
    wx = vi * torch.cos(psi_i) - vj * torch.cos(psi_j)
    wy = vi * torch.sin(psi_i) - vj * torch.sin(psi_j)
    return barrier_xy(rx, ry, wx, wy, 5.0)


def sampled_h(p, ri, rj, count: int, rng: np.random.Generator) -> torch.Tensor:  # type: ignore[no-untyped-def]
    """h at ``count`` random states of the set per pair (half of each coordinate at an end
    of its interval, where minimisers live), ``(count, Q)``."""
    q = p.r_east.shape[0]

    def u(shape):  # type: ignore[no-untyped-def]
        x = rng.uniform(-1.0, 1.0, shape)
        ends = rng.random(shape) < 0.5
        x[ends] = np.sign(x[ends])
        return torch.as_tensor(x, dtype=p.r_east.dtype)

    half = (ri + rj) * 60.0
    rx = p.r_east + half * u((count, q))
    ry = p.r_north + half * u((count, q))
    vi = p.own_speed + ri * 2.0 * u((count, q))
    vj = p.speed + rj * 2.0 * u((count, q))
    psi_i = p.own_heading + ri * KAPPA_PSI * u((count, q))
    psi_j = p.heading + rj * KAPPA_PSI * u((count, q))
    return h_of(rx, ry, vi, psi_i, vj, psi_j)


def grid_h(p, r: float, points: int = 25) -> torch.Tensor:  # type: ignore[no-untyped-def]
    """The minimum of h over a dense grid of both headings and the four speed corners, with
    r at its exact minimiser for those (clipped free minimiser): ``(Q,)``, a feasible value."""
    best = torch.full_like(p.r_east, math.inf)
    offsets = torch.linspace(-1.0, 1.0, points, dtype=p.r_east.dtype)
    half = 2 * r * 60.0
    for si in (-1.0, 1.0):
        for sj in (-1.0, 1.0):
            vi, vj = p.own_speed + si * r * 2.0, p.speed + sj * r * 2.0
            for oi in offsets:
                psi_i = p.own_heading + oi * r * KAPPA_PSI
                for oj in offsets:
                    psi_j = p.heading + oj * r * KAPPA_PSI
                    wx = vi * torch.cos(psi_i) - vj * torch.cos(psi_j)
                    wy = vi * torch.sin(psi_i) - vj * torch.sin(psi_j)
                    rx = torch.clamp(-2.5 * wx, p.r_east - half, p.r_east + half)
                    ry = torch.clamp(-2.5 * wy, p.r_north - half, p.r_north + half)
                    best = torch.minimum(best, barrier_xy(rx, ry, wx, wy, 5.0))
    return best


def assert_in_set(sol, p, ri, rj) -> None:  # type: ignore[no-untyped-def]
    tol = 1e-9
    assert ((sol.r_east - p.r_east).abs() <= (ri + rj) * 60.0 + tol).all()
    assert ((sol.r_north - p.r_north).abs() <= (ri + rj) * 60.0 + tol).all()
    assert ((sol.own_speed - p.own_speed).abs() <= ri * 2.0 + tol).all()
    assert ((sol.speed - p.speed).abs() <= rj * 2.0 + tol).all()
    assert (wrap(sol.own_heading - p.own_heading).abs() <= ri * KAPPA_PSI + 1e-9).all()
    assert (wrap(sol.heading - p.heading).abs() <= rj * KAPPA_PSI + 1e-9).all()


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), r_max=st.floats(0.0, 1.0))
def test_exact_with_heading_is_below_sampled_states_and_the_paper_form(seed: int, r_max: float) -> None:
    o = random_rows(seed)
    exact = pairwise_worst_case(L, o, r_max, bounds=HEADING, solver="exact")
    paper = pairwise_worst_case(L, o, r_max, bounds=HEADING, solver="paper")
    p = exact.pairs
    if not p.r_east.numel():
        return
    tol = 1e-7 * (1.0 + exact.barrier.abs())
    samples = sampled_h(p, r_max, r_max, 256, np.random.default_rng(seed))
    assert (exact.barrier <= samples.min(0).values + tol).all()
    assert (exact.barrier <= paper.barrier + tol).all()
    for sol in (exact, paper):
        assert_in_set(sol, p, r_max, r_max)
        # the reported barrier is h at the reported state
        np.testing.assert_allclose(
            sol.barrier, h_of(sol.r_east, sol.r_north, sol.own_speed, sol.own_heading, sol.speed, sol.heading),
            rtol=1e-9, atol=1e-6)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31), r_max=st.floats(0.05, 1.0))
@example(seed=538, r_max=0.9375)  # six fixed sweeps stopped a start 0.15 above the grid here
def test_exact_with_heading_is_below_a_dense_heading_grid(seed: int, r_max: float) -> None:
    o = random_rows(seed)
    exact = pairwise_worst_case(L, o, r_max, bounds=HEADING, solver="exact")
    if not exact.pairs.r_east.numel():
        return
    grid = grid_h(exact.pairs, r_max)
    assert (exact.barrier <= grid + 1e-7 * (1.0 + grid.abs())).all()


@pytest.mark.parametrize("geometry", [HEAD_ON, CROSSING, MERGING], ids=["head_on", "crossing", "merging"])
@pytest.mark.parametrize("solver", ["paper", "exact"])
def test_heading_uncertainty_only_lowers_the_worst_barrier(geometry, solver: str) -> None:  # type: ignore[no-untyped-def]
    o = rows(L, [geometry])
    exact_heading = worst_case_state(L, o, 0.5, bounds=HEADING, solver=solver).min_barrier
    paper_set = worst_case_state(L, o, 0.5, bounds=PAPER_BOUNDS, solver="exact").min_barrier
    if solver == "exact":
        assert (exact_heading <= paper_set + 1e-9).all()
    # Head-on: turning the intruder by kappa_psi R toward r* makes the pair close faster.
    assert torch.isfinite(exact_heading).all()


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31), r_max=st.floats(0.0, 1.0), solver=st.sampled_from(["paper", "exact"]))
def test_zero_heading_bound_is_the_paper_set_exactly(seed: int, r_max: float, solver: str) -> None:
    o = random_rows(seed)
    zero = GNSSBounds(kappa_pos_m=60.0, kappa_speed_mps=2.0, kappa_heading_rad=0.0)
    assert torch.equal(worst_case_observation(L, o, r_max, bounds=zero, solver=solver),
                       worst_case_observation(L, o, r_max, solver=solver))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31), r_max=st.floats(0.0, 1.0), solver=st.sampled_from(["paper", "exact"]),
       bounds=st.sampled_from([PAPER_BOUNDS, HEADING]))
def test_per_aircraft_bounds_equal_to_R_max_give_the_uniform_worst_case(
        seed: int, r_max: float, solver: str, bounds: GNSSBounds) -> None:
    o = random_rows(seed)
    b, n = o.shape[:2]
    uniform = worst_case_state(L, o, r_max, bounds=bounds, solver=solver)
    per = worst_case_state(L, o, r_max, bounds=bounds, solver=solver,
                           own_R_max=torch.full((b, n), r_max, dtype=o.dtype),
                           intruder_R_max=torch.full((b, n, L.num_intruders), r_max, dtype=o.dtype))
    torch.testing.assert_close(per.barrier, uniform.barrier, rtol=1e-9, atol=1e-6)
    torch.testing.assert_close(per.r, uniform.r, rtol=1e-9, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31), solver=st.sampled_from(["paper", "exact"]),
       bounds=st.sampled_from([PAPER_BOUNDS, HEADING]))
def test_per_aircraft_bounds_are_a_state_of_each_aircrafts_own_box(seed: int, solver: str,
                                                                   bounds: GNSSBounds) -> None:
    """Observer bound R_i, intruder bound R_j per slot: the relative box half-width is
    (R_i + R_j) kappa_p, speeds within R kappa_v of each aircraft's; the exact solver is below
    every sampled state of that set."""
    o = random_rows(seed)
    rng = np.random.default_rng(seed)
    b, n = o.shape[:2]
    own_R = torch.as_tensor(rng.uniform(0, 1, (b, n)), dtype=o.dtype)
    intruder_R = torch.as_tensor(rng.uniform(0, 1, (b, n, L.num_intruders)), dtype=o.dtype)
    sol = pairwise_worst_case(L, o, 1.0, bounds=bounds, solver=solver, own_R_max=own_R, intruder_R_max=intruder_R)
    p = sol.pairs
    if not p.r_east.numel():
        return
    ri = own_R.reshape(-1)[p.row]
    rj = intruder_R.reshape(-1)[p.row * L.num_intruders + p.slot]
    tol = 1e-9
    assert ((sol.r_east - p.r_east).abs() <= (ri + rj) * 60.0 + tol).all()
    assert ((sol.own_speed - p.own_speed).abs() <= ri * 2.0 + tol).all()
    assert ((sol.speed - p.speed).abs() <= rj * 2.0 + tol).all()
    if solver == "exact" and bounds is HEADING:
        samples = sampled_h(p, ri, rj, 128, rng)
        assert (sol.barrier <= samples.min(0).values + 1e-7 * (1 + sol.barrier.abs())).all()


def test_per_aircraft_bounds_are_checked() -> None:
    o = random_rows(0)
    with pytest.raises(ValueError, match="intruder_R_max must have shape"):
        worst_case_state(L, o, 0.5, intruder_R_max=torch.zeros(5))
    with pytest.raises(ValueError, match="own_R_max must be in"):
        worst_case_state(L, o, 0.5, own_R_max=torch.full(o.shape[:2], 2.0, dtype=o.dtype))


@pytest.mark.parametrize("solver", ["paper", "exact"])
def test_the_observation_filter_writes_worst_case_headings(solver: str) -> None:
    # Crossing (head-on headings are already the worst: the intruder flies straight at r*).
    o = rows(L, [CROSSING])
    out = worst_case_observation(L, o, 0.5, bounds=HEADING, solver=solver)
    col = L.intruder_column(0, "heading")
    turn = float(wrap(out[..., 0, col] - o[..., 0, col]).abs().max())
    assert 0 < turn <= 0.5 * KAPPA_PSI + 1e-9
    assert (out[..., 1] - o[..., 1]).abs().max() <= 0.5 * KAPPA_PSI + 1e-9  # own heading
