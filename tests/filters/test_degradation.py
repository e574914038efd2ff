"""GNSS degradation o = (1 - R) s + R xi: hand-worked adversary, invariants, generators."""

from __future__ import annotations

import pytest
import torch
from filter_cases import (
    CROSSING,
    HEAD_ON,
    IN_TRAIL,
    LAYOUT2,
    MERGING,
    dense_pairs,
    random_rows,
    rows,
)
from hypothesis import given, settings
from hypothesis import strategies as st

from uas_sep_env.bounds import GNSSBounds
from uas_sep_env.filters import GNSSDegrader, adversarial_observation, worst_case_state
from uas_sep_env.filters.degradation import degradation_margins

MODELS = ["adversarial", "contamination", "uniform"]


def degrade_observation(layout, truth, R, model="adversarial", seed=0, **params):  # type: ignore[no-untyped-def]
    """The threat model ``model`` as a standalone stage, seeded."""
    return GNSSDegrader(R, model=model, layout=layout, seed=seed, **params)(truth)

L = LAYOUT2
SPEED, GOAL = L.own_index("speed"), L.own_index("distance_to_goal")
EAST, NORTH = L.intruder_column(0, "rel_east"), L.intruder_column(0, "rel_north")
INTRUDER_SPEED = L.intruder_column(0, "speed")


def degraded(geometry, adversary: str = "hide_danger") -> list[float]:
    o = adversarial_observation(L, rows(L, [geometry]), 0.5, adversary=adversary)[0]
    return [o[EAST].item(), o[NORTH].item(), o[SPEED].item(), o[INTRUDER_SPEED].item(),
            o[GOAL].item()]


# R = 0.5, kappa_p = 60 m, kappa_v = 2 m/s: each aircraft moves R kappa_p = 30 m per axis,
# so the relative position moves 2 R kappa_p = 60 m; speeds move R kappa_v = 1 m/s.
def test_hide_danger_head_on() -> None:
    # r = (-400, 0); sign(0) -> +1: r~ = (-400 - 60, 0 + 60) = (-460, 60), rel~ = (460, -60).
    # r~.d_i = -460 < 0 -> v~_i = 20 - 1 = 19 (looks slower, less closing);
    # d_j = (-1, 0): r~.d_j = 460 > 0 -> v~_j = 20 - 1 = 19.
    # Own displacement u = 30 sign(r) = (-30, 30): u.d_i < 0 (pushed back) -> dg~ = 5030.
    assert degraded(HEAD_ON) == pytest.approx([460.0, -60.0, 19.0, 19.0, 5030.0])


def test_hide_danger_crossing() -> None:
    # r = (-300, 300) -> r~ = (-360, 360), rel~ = (360, -360); r~.d_i = -360 -> v~_i = 19;
    # d_j = (0, 1): r~.d_j = 360 -> v~_j = 19; u = (-30, 30), u.d_i < 0 -> dg~ = 5030.
    assert degraded(CROSSING) == pytest.approx([360.0, -360.0, 19.0, 19.0, 5030.0])


def test_hide_danger_in_trail() -> None:
    # r = (-200, 0) -> r~ = (-260, 60), rel~ = (260, -60); r~.d_i = -260 -> v~_i = 30 - 1 = 29;
    # d_j = (1, 0): r~.d_j = -260 -> v~_j = 20 + 1 = 21 (the leader seems to pull away).
    assert degraded(IN_TRAIL) == pytest.approx([260.0, -60.0, 29.0, 21.0, 5030.0])


def test_hide_danger_merging() -> None:
    # r = (-150, -150) -> r~ = (-210, -210), rel~ = (210, 210); r~.d_i = -210 -> v~_i = 19.
    # d_j = (1, -1)/sqrt2 is perpendicular to r~: r~.d_j = 0 analytically, so the adversary
    # gains nothing from v_j and round-off picks the side; only the bound is checked.
    east, north, own, intruder, goal = degraded(MERGING)
    assert [east, north, own, goal] == pytest.approx([210.0, 210.0, 19.0, 5030.0])
    assert abs(intruder - 20.0) == pytest.approx(1.0)


def test_show_danger_crossing_is_the_paper_worst_case() -> None:
    # r~ = r - 60 sign(r) = (-240, 240); v~_i = 20 + 1 (r~.d_i < 0), v~_j = 20 + 1; u = (30, -30)
    # moves the own aircraft forward: dg~ = 4970.
    assert degraded(CROSSING, "show_danger") == pytest.approx([240.0, -240.0, 21.0, 21.0, 4970.0])
    # Observed h = |(-240, 240)|^2 - 1e4 + 5 (-240 * 21 - 240 * 21) = 115200 - 10000 - 50400.
    truth = rows(L, [CROSSING])
    state = worst_case_state(L, truth, 0.5, solver="paper")
    assert state.min_barrier[0].item() == pytest.approx(54_800.0)


def test_own_quantities_against_most_critical_intruder() -> None:
    # Slot 0 far and diverging (h large), slot 1 the in-trail leader (h = 20000): the own speed
    # is pushed against slot 1 (r~.d_i < 0 -> 29), as in the one-intruder case.
    far = (600.0, 600.0, 20.0, 0.785)
    two = rows(L, [((30.0, 0.0, 5000.0, 1.0), [far, (200.0, 0.0, 20.0, 0.0)])])
    o = adversarial_observation(L, two, 0.5)
    assert o[0, SPEED].item() == pytest.approx(29.0)


def _bounds_hold(truth: torch.Tensor, out: torch.Tensor, scale: float) -> None:
    """The per-aircraft-quantity invariant: positions R kappa_p per aircraft (2 R kappa_p on a
    relative position), speeds R kappa_v, goal R kappa_p; the rest exact."""
    s, o = dense_pairs(L, truth), dense_pairs(L, out, active=dense_pairs(L, truth).active)
    eps = 1e-9
    assert ((o.r - s.r).abs() <= 2 * scale * 60.0 + eps).all()
    assert ((o.speed - s.speed).abs() <= scale * 2.0 + eps).all()
    assert ((o.own_speed - s.own_speed).abs() <= scale * 2.0 + eps).all()
    assert ((o.distance_to_goal - s.distance_to_goal).abs() <= scale * 60.0 + eps).all()
    for name in ("heading", "previous_action"):
        c = L.own_index(name)
        assert torch.equal(out[..., c], truth[..., c])
    for k in range(L.num_intruders):
        for name in ("heading", "valid"):
            c = L.intruder_column(k, name)
            assert torch.equal(out[..., c], truth[..., c])
    # Zeros stay zeros: inactive rows entirely, invalid slots entirely.
    zero = truth == 0
    inactive = ~s.active
    assert (out[inactive] == 0).all()
    _, slots_out = L.split(out)
    assert (slots_out[~s.valid] == 0).all()
    assert zero.shape == out.shape


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31), R=st.floats(0.0, 1.0),
       model=st.sampled_from(MODELS),
       adversary=st.sampled_from(["hide_danger", "show_danger"]))
def test_degraded_within_R_kappa_and_truth_in_uncertainty_set(seed: int, R: float, model: str,
                                                              adversary: str) -> None:
    truth = random_rows(seed)
    params = {} if model == "uniform" else {"adversary": adversary}
    out = degrade_observation(L, truth, R, model=model, seed=seed, **params)
    # Equivalently, the truth lies in U(o, R): |s - o|_inf <= R kappa per aircraft quantity.
    _bounds_hold(truth, out, 1.0 if model == "contamination" else R)
    if model == "contamination":  # each row is either the truth or the fully adversarial one
        full = adversarial_observation(L, truth, 1.0, adversary=adversary)
        same = (out == truth).all(-1) | (out == full).all(-1)
        assert same.all()


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31), model=st.sampled_from(MODELS))
def test_R_zero_is_identity(seed: int, model: str) -> None:
    truth = random_rows(seed)
    out = degrade_observation(L, truth, 0.0, model=model)
    assert torch.equal(out, truth)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), R=st.floats(0.0, 1.0))
def test_paper_worst_case_undoes_hidden_separation(seed: int, R: float) -> None:
    # hide_danger sets r~ = r + 2 R kappa_p sign(r); the paper form at R_max = R subtracts
    # 2 R kappa_p sign(r~) = 2 R kappa_p sign(r): the true relative positions come back.
    truth = random_rows(seed)
    state = worst_case_state(L, adversarial_observation(L, truth, R), R, solver="paper")
    s = dense_pairs(L, truth)
    assert torch.allclose(state.r[s.valid], s.r[s.valid], atol=1e-9)


def test_contamination_R_one_is_adversarial_R_one() -> None:
    truth = random_rows(7)
    full = degrade_observation(L, truth, 1.0, model="contamination")
    assert torch.equal(full, adversarial_observation(L, truth, 1.0))


def test_per_row_R() -> None:
    truth = random_rows(3)
    out = degrade_observation(L, truth, torch.tensor([0.0, 0.5], dtype=torch.float64))
    assert torch.equal(out[0], truth[0])
    assert torch.equal(out[1], degrade_observation(L, truth, 0.5)[1])


def test_degrader_streams_are_owned_and_seeded() -> None:
    truth = random_rows(11)
    global_state = torch.random.get_rng_state()
    a = GNSSDegrader(0.5, model="uniform", layout=L, seed=1).degrade(truth)
    b = GNSSDegrader(0.5, model="uniform", layout=L, seed=1).degrade(truth)
    c = GNSSDegrader(0.5, model="uniform", layout=L, seed=2).degrade(truth)
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert torch.equal(torch.random.get_rng_state(), global_state)
    # Successive calls of one object draw fresh numbers (a step counter advances).
    d = GNSSDegrader(0.5, model="uniform", layout=L, seed=1)
    assert not torch.equal(d(truth), d(truth))


def test_deprecated_model_names_still_work() -> None:
    truth = random_rows(12)
    with pytest.warns(DeprecationWarning, match="adversarial"):
        old = GNSSDegrader(0.5, model="deterministic", layout=L)
    assert torch.equal(old(truth), degrade_observation(L, truth, 0.5))
    with pytest.warns(DeprecationWarning, match="contamination"):
        GNSSDegrader(0.5, model="probabilistic", layout=L)
    with pytest.warns(DeprecationWarning, match="bounds"):
        legacy = GNSSDegrader(0.5, layout=L, kappa_pos_m=30.0)
    assert legacy.bounds == GNSSBounds(kappa_pos_m=30.0)


def test_degrader_numpy_in_numpy_out() -> None:
    truth = random_rows(5, dtype=torch.float32).numpy()
    out = GNSSDegrader(0.3, layout=L).degrade(truth)
    assert type(out) is type(truth) and out.dtype == truth.dtype and out.shape == truth.shape


def test_margins() -> None:
    assert degradation_margins(0.5) == (60.0, 1.0)
    assert degradation_margins(0.5, full_when_positive=True) == (120.0, 2.0)
    assert degradation_margins(0.0, full_when_positive=True) == (0.0, 0.0)
    assert GNSSDegrader(0.5, model="contamination").margins() == (120.0, 2.0)


@pytest.mark.parametrize(("kwargs", "error"), [
    ({"R": -0.1}, ValueError), ({"R": 1.5}, ValueError), ({"R": float("nan")}, ValueError),
    ({"R": "0.5"}, TypeError), ({"R": torch.tensor([0.2, 1.2])}, ValueError),
    ({"R": 0.5, "bounds": {"kappa_pos_m": -1.0}}, ValueError),
    ({"R": 0.5, "bounds": {"kappa_speed_mps": -1.0}}, ValueError),
    ({"R": 0.5, "alpha_s": 0.0}, ValueError), ({"R": 0.5, "model": "gaussian"}, ValueError),
    ({"R": 0.5, "adversary": "sneaky"}, ValueError), ({"R": 0.5, "model": 3}, TypeError),
])
def test_bad_parameters(kwargs: dict, error: type) -> None:
    with pytest.raises(error):
        GNSSDegrader(**kwargs)


def test_bad_observations() -> None:
    degrader = GNSSDegrader(0.5, layout=L)
    with pytest.raises(ValueError, match="shape"):
        degrader.degrade(torch.zeros(3, L.size + 1))
    with pytest.raises(ValueError, match="shape"):
        degrader.degrade(torch.zeros(L.size))
    with pytest.raises(TypeError):
        degrader.degrade("not an array")
    with pytest.raises(TypeError):
        degrader.degrade(torch.zeros(3, L.size, dtype=torch.int64).numpy().astype(bool))
    with pytest.raises(ValueError, match="R"):
        degrade_observation(L, torch.zeros(2, 3, L.size), torch.tensor([0.1, 0.2, 0.3]))


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf")])
@pytest.mark.parametrize("model", MODELS)
def test_non_finite_observations_are_rejected(model: str, value: float) -> None:
    truth = random_rows(4)
    bad = truth.clone()
    bad[0, 0, L.intruder_column(0, "rel_east")] = value
    with pytest.raises(ValueError, match="finite"):
        degrade_observation(L, bad, 0.5, model=model)


def test_nan_validity_flag_is_rejected() -> None:
    truth = random_rows(5)
    bad = truth.clone()
    bad[0, 0, L.intruder_column(0, "valid")] = float("nan")
    with pytest.raises(ValueError, match="finite"):
        degrade_observation(L, bad, 0.5)
    bad[0, 0, L.intruder_column(0, "valid")] = 0.7
    with pytest.raises(ValueError, match="validity"):
        degrade_observation(L, bad, 0.5)


@pytest.mark.parametrize("model", MODELS)
def test_input_is_not_modified(model: str) -> None:
    from uas_sep_env.filters import worst_case_observation

    truth = random_rows(21)
    copy = truth.clone()
    degrade_observation(L, truth, 0.8, model=model)
    worst_case_observation(L, truth, 0.8, solver="exact")
    assert torch.equal(truth, copy)
