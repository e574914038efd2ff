"""The predictive filter's compiled kernel against its torch reference: same slack (to float64
rounding) and the same decisions, on random rows and on the rows of real episodes."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from filter_cases import LAYOUT2, random_rows
from hypothesis import given, settings
from hypothesis import strategies as st

from uas_sep_env import UASSepTorchEnv
from uas_sep_env.bounds import PAPER_BOUNDS, GNSSBounds
from uas_sep_env.filters import plan_kernel
from uas_sep_env.filters.cbf import select_action
from uas_sep_env.filters.predictive import plan_pairs, predictive_assessment, speed_law
from uas_sep_env.keys import ACTION_KEY
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.stages import PredictiveSafetyFilter


def _both(o: torch.Tensor, r_max: float, **kw) -> tuple[torch.Tensor, torch.Tensor]:  # type: ignore[no-untyped-def]
    kw = {"horizon_s": 30, "d_safe_m": 200.0, "bounds": PAPER_BOUNDS, **kw}
    return (predictive_assessment(LAYOUT2, o, r_max, kernel="torch", **kw),
            predictive_assessment(LAYOUT2, o, r_max, kernel="fused", **kw))


def _near_ties(slack: torch.Tensor, atol: float) -> torch.Tensor:
    """``(...,)`` aircraft whose decision rests on a difference below ``atol`` (m): a code's
    slack within ``atol`` of 0 (certified or not) or two codes' slacks within ``atol`` of each
    other (the least-violating choice) -- where float64 rounding may decide either way."""
    finite = torch.where(torch.isfinite(slack), slack, torch.zeros_like(slack))
    at_zero = (torch.isfinite(slack) & (slack.abs() <= atol)).any(-1)
    gaps = (finite.unsqueeze(-1) - finite.unsqueeze(-2)).abs()
    off_diagonal = ~torch.eye(slack.shape[-1], dtype=torch.bool)
    tied = ((gaps <= atol) & off_diagonal).flatten(-2).any(-1)
    return at_zero | tied


def _same_decisions(reference: torch.Tensor, fast: torch.Tensor, atol: float = 1e-8) -> None:
    """Equal filtered codes and override flags, except where the decision is a near-tie (the
    slacks agree to ``atol``, checked by the callers; a tie may then go either way)."""
    active = torch.ones(reference.shape[:-1], dtype=torch.bool)
    decided = ~_near_ties(reference, atol)
    for nominal in range(3):
        codes = torch.full(reference.shape[:-1], nominal)
        for fallback in ("least_violating", "nominal"):
            a = select_action(reference, codes, active, fallback)
            b = select_action(fast, codes, active, fallback)
            assert torch.equal(a[0][decided], b[0][decided]) and torch.equal(a[1][decided], b[1][decided])


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31), r_max=st.floats(0.0, 1.0), horizon=st.integers(1, 60),
       backup=st.sampled_from(["best", "hold_action"]), right_of_way=st.booleans(),
       solver=st.sampled_from(["paper", "exact"]))
def test_kernel_equals_the_reference_in_float64(seed: int, r_max: float, horizon: int, backup: str,
                                                right_of_way: bool, solver: str) -> None:
    o = random_rows(seed, batch=3, n=4)
    reference, fast = _both(o, r_max, horizon_s=horizon, backup=backup, right_of_way=right_of_way, solver=solver)
    assert torch.equal(torch.isinf(reference), torch.isinf(fast))
    finite = torch.isfinite(reference)
    assert torch.allclose(reference[finite], fast[finite], rtol=0.0, atol=1e-8)
    _same_decisions(reference, fast)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31), r_max=st.floats(0.0, 1.0))
def test_kernel_covers_heading_and_per_aircraft_bounds_through_the_torch_worst_case(seed: int, r_max: float) -> None:
    o = random_rows(seed)
    heading = GNSSBounds(kappa_heading_rad=0.2)
    reference, fast = _both(o, r_max, bounds=heading)
    finite = torch.isfinite(reference)
    assert torch.allclose(reference[finite], fast[finite], rtol=0.0, atol=1e-8)
    own = torch.full(o.shape[:-1], r_max / 2, dtype=o.dtype)
    reference, fast = _both(o, r_max, own_R_max=own)
    assert torch.allclose(reference[torch.isfinite(reference)], fast[torch.isfinite(reference)], rtol=0.0, atol=1e-8)


@pytest.mark.parametrize("seed", range(5))
def test_float32_rows_differ_from_the_reference_only_by_its_rounding(seed: int) -> None:
    o = random_rows(seed, batch=4, n=5, dtype=torch.float32)
    reference, fast = _both(o, 0.5)
    finite = torch.isfinite(reference)
    assert fast.dtype == torch.float32
    assert torch.allclose(reference[finite], fast[finite], rtol=0.0, atol=2e-2)


def test_the_first_sample_shortcut_and_the_vertex_formula_on_hand_cases() -> None:
    """``stretch_min_sq`` is the integer minimum of a quadratic; a diverging pair's closest
    sample is its first one, for every plan."""
    law = speed_law(30)
    rng = np.random.default_rng(0)
    for _ in range(200):
        p, v = rng.normal(0, 300, 2), rng.normal(0, 30, 2)
        m_max = float(rng.integers(1, 40))
        brute = min(float(np.sum((p + m * v) ** 2)) for m in range(1, int(m_max) + 1))
        assert plan_kernel.stretch_min_sq(p[0], p[1], v[0], v[1], m_max) == pytest.approx(brute, rel=1e-12)
    # Intruder 300 m behind-left, slower, same heading: diverging for any own speed.
    pairs = plan_pairs(np.array([0]), np.array([300.0]), np.array([50.0]), np.array([20.0]), np.array([7.5]),
                       (np.array([1.0]), np.array([0.0]), np.array([1.0]), np.array([0.0])))
    worst = np.full((1, 3), np.inf)
    plan_kernel.predictive_rows(pairs, law, True, 0.0, worst)
    for code in range(3):
        v1 = min(max(20.0 + 2.57 * (code - 1), 7.5), 36.0)
        assert worst[0, code] == pytest.approx(np.hypot(300.0 + v1 - 7.5, 50.0), rel=1e-12)


def test_decisions_on_real_episode_rows_equal_the_reference() -> None:
    """Rows of a degraded rollout (float32): the kernel's codes equal the reference's taken on
    the same rows in float64, every step."""
    torch.set_num_threads(1)
    env = UASSepTorchEnv(num_envs=4, seed=3, validate_actions=False)
    layout = ObservationLayout()
    td = env.reset()
    stage = PredictiveSafetyFilter(0.5, layout=layout)
    rng = torch.Generator().manual_seed(0)
    checked = 0
    for step in range(120):
        codes = torch.randint(0, 3, (4, env.n_flights), generator=rng)
        td[ACTION_KEY] = codes
        td = env.step(td)["next"]
        if step % 4:
            continue
        o = td["agents", "observation"]
        fast = predictive_assessment(layout, o, 0.5, horizon_s=30, d_safe_m=200.0, bounds=PAPER_BOUNDS)
        reference = predictive_assessment(layout, o.double(), 0.5, horizon_s=30, d_safe_m=200.0,
                                          bounds=PAPER_BOUNDS, kernel="torch")
        active = torch.ones(reference.shape[:-1], dtype=torch.bool)
        a = select_action(fast.double(), codes, active, stage.fallback)[0]
        b = select_action(reference, codes, active, stage.fallback)[0]
        assert torch.equal(a, b)
        checked += int(torch.isfinite(reference).all(-1).sum())  # aircraft with an intruder in view
    assert checked > 50
