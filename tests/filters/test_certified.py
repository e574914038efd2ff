"""The certified filter's guarantee, tested against simulated true trajectories.

Encounters are drawn at random (hypothesis) and adversarially; the truth is any state in the
uncertainty box around the observation, intruders fly at constant velocity, the own aircraft
flies the certified plan with the environment's speed law, and the separation is checked in
continuous time (exactly, per linear piece). A certified plan must never come within
``D_safe``; a counterexample search (random corners and a coordinate search over the box)
must find none."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from filter_cases import random_rows, rows
from hypothesis import given, settings
from hypothesis import strategies as st

from uas_sep_env.bounds import GNSSBounds
from uas_sep_env.constants import MAX_SPEED_MPS, MIN_SPEED_MPS, SPEED_STEP_MPS
from uas_sep_env.filters.certified import certified_assessment, plan_errors
from uas_sep_env.filters.pairs import read_pairs
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.stages import CertifiedSafetyFilter, make_filter

K = 3
LAYOUT = ObservationLayout(num_intruders=K)
D = 100.0
KAPPA = GNSSBounds()  # 60 m, 2 m/s


def _segment_min(p: np.ndarray, v: np.ndarray, duration: float) -> float:
    """Exact least ``|p + s v|`` over ``0 <= s <= duration``."""
    vv = float(v @ v)
    s = 0.0 if vv == 0 else min(max(-float(p @ v) / vv, 0.0), duration)
    return float(np.hypot(*(p + s * v)))


def true_min_separation(own: tuple[float, float], own_speed: float, intruders: list[tuple[float, ...]],
                        first: int, backup: int, horizon: float) -> float:
    """Least true separation over ``[0, horizon]`` s (continuous) of the own aircraft flying
    plan ``(first, backup)`` from ``own_speed`` along heading ``own[1]``, against intruders
    ``(rel_east, rel_north, speed, heading)`` (intruder minus own) at constant velocity."""
    d_i = np.array([math.cos(own[1]), math.sin(own[1])])
    best = math.inf
    for rel_e, rel_n, speed, heading in intruders:
        u = speed * np.array([math.cos(heading), math.sin(heading)])
        r = -np.array([rel_e, rel_n])  # p_i - p_j
        v = own_speed
        for k in range(math.ceil(horizon)):
            change = (first if k == 0 else backup) - 1
            v = min(max(v + SPEED_STEP_MPS * change, MIN_SPEED_MPS), MAX_SPEED_MPS)
            w = v * d_i - u
            best = min(best, _segment_min(r, w, min(1.0, horizon - k)))
            r = r + w
    return best


def _encounter(rng: np.random.Generator, n_intruders: int, close: bool) -> tuple:
    own_heading = rng.uniform(-math.pi, math.pi)
    own_speed = rng.uniform(MIN_SPEED_MPS, MAX_SPEED_MPS)
    intruders = []
    for _ in range(n_intruders):
        radius = rng.uniform(150.0, 450.0 if close else 750.0)
        bearing = rng.uniform(-math.pi, math.pi)
        rel = radius * np.array([math.cos(bearing), math.sin(bearing)])
        # Headings aimed near the own aircraft's future position half the time (conflicts).
        aim = math.atan2(-rel[1], -rel[0]) + rng.normal(0.0, 0.4)
        heading = aim if rng.random() < 0.5 else rng.uniform(-math.pi, math.pi)
        intruders.append((float(rel[0]), float(rel[1]), float(rng.uniform(MIN_SPEED_MPS, MAX_SPEED_MPS)),
                          float(heading)))
    return (own_speed, own_heading), intruders


def _observe(truth: tuple, errors: np.ndarray) -> torch.Tensor:
    """The observation row of a true encounter with errors ``(own dv, then per intruder
    (d rel_e, d rel_n, dv))`` (inside the box when each is within its bound)."""
    (own_speed, own_heading), intruders = truth
    slots = [(e + errors[1 + 3 * k], n + errors[2 + 3 * k], s + errors[3 + 3 * k], h)
             for k, (e, n, s, h) in enumerate(intruders)]
    return rows(LAYOUT, [((own_speed + errors[0], own_heading, 5000.0, 0.0), slots)])


def _bounds(r_max: float, n: int) -> np.ndarray:
    """Half-widths of the error vector of :func:`_observe`: relative positions ``2 delta_p``
    per axis (both aircraft's boxes), speeds ``delta_v``."""
    dp, dv = r_max * KAPPA.kappa_pos_m, r_max * KAPPA.kappa_speed_mps
    return np.array([dv] + [2 * dp, 2 * dp, dv] * n)


def _certified_plans(observation: torch.Tensor, r_max: float, horizon: int,
                     model: str = "constant_velocity") -> list[tuple[int, int, float]]:
    pairs = read_pairs(LAYOUT, observation)
    result = certified_assessment(pairs, r_max, horizon_s=horizon, bounds=KAPPA, d_safe_m=D, intruder_model=model)
    slack, backup = result.slack[0], result.backup[0]
    return [(a, int(backup[a]), float(slack[a])) for a in range(3) if slack[a] >= 0]


def _truth_from(observation_truth: tuple, errors: np.ndarray) -> tuple:
    """The true encounter whose observation with ``errors`` is the given one."""
    (own_speed, own_heading), intruders = observation_truth
    true_own = own_speed - errors[0]
    slots = [(e - errors[1 + 3 * k], n - errors[2 + 3 * k], s - errors[3 + 3 * k], h)
             for k, (e, n, s, h) in enumerate(intruders)]
    return (true_own, own_heading), slots


def _changed(intruders: list[tuple[float, ...]], changes: np.ndarray) -> list[tuple[float, ...]]:
    """The intruders with their speeds changed at the decision time (the ``"one_change"``
    model: by at most one action, then held)."""
    return [(e, n, s + c, h) for (e, n, s, h), c in zip(intruders, changes, strict=True)]


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**31), r_max=st.sampled_from([0.0, 0.3, 0.7, 1.0]), n=st.integers(1, K),
       horizon=st.integers(1, 30), close=st.booleans(), model=st.sampled_from(["constant_velocity", "one_change"]))
def test_a_certified_plan_never_loses_separation_for_any_truth_in_the_box(seed: int, r_max: float, n: int,
                                                                          horizon: int, close: bool,
                                                                          model: str) -> None:
    rng = np.random.default_rng(seed)
    truth = _encounter(rng, n, close)
    half = _bounds(r_max, n)
    errors = rng.uniform(-half, half) if rng.random() < 0.5 else half * rng.choice([-1.0, 1.0], half.shape)
    observation = _observe(truth, errors)
    changes = np.zeros(n) if model == "constant_velocity" else SPEED_STEP_MPS * rng.choice([-1.0, 0.0, 1.0], n)
    for first, backup, _ in _certified_plans(observation, r_max, horizon, model):
        separation = true_min_separation(truth[0], truth[0][0], _changed(truth[1], changes), first, backup, horizon)
        assert separation >= D - 1e-6, (seed, first, backup, separation)


def _worst_truth(observed: tuple, half: np.ndarray, first: int, backup: int, horizon: int,
                 rng: np.random.Generator, change: float = 0.0) -> float:
    """Counterexample search over the box: random points and corners, then a coordinate
    search (each coordinate tried at both ends, the centre and two random points, kept when
    the separation drops) from the best of them."""
    n = len(observed[1])
    half = np.concatenate([half, np.full(n, change)])  # the intruders' speed changes (one_change)

    def separation(e: np.ndarray) -> float:
        own, intruders = _truth_from(observed, e[:-n])
        return true_min_separation(own, own[0], _changed(intruders, e[-n:]), first, backup, horizon)

    starts = [rng.uniform(-half, half) for _ in range(20)] + [half * rng.choice([-1.0, 1.0], half.shape)
                                                            for _ in range(20)]
    best_e = min(starts, key=separation)
    best = separation(best_e)
    for _ in range(3):
        for c in range(half.size):
            for value in (-half[c], half[c], 0.0, *rng.uniform(-half[c], half[c], 2)):
                trial = best_e.copy()
                trial[c] = value
                s = separation(trial)
                if s < best:
                    best, best_e = s, trial
    return best


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31), r_max=st.sampled_from([0.3, 0.7, 1.0]), n=st.integers(1, 2),
       model=st.sampled_from(["constant_velocity", "one_change"]))
def test_a_counterexample_search_over_the_box_finds_none(seed: int, r_max: float, n: int, model: str) -> None:
    rng = np.random.default_rng(seed)
    horizon = 20
    truth = _encounter(rng, n, close=False)
    observed = truth  # the observation's own numbers; the truths searched lie around them
    observation = _observe(observed, np.zeros(1 + 3 * n))
    half = _bounds(r_max, n)
    change = SPEED_STEP_MPS if model == "one_change" else 0.0
    for first, backup, slack in _certified_plans(observation, r_max, horizon, model):
        worst = _worst_truth(observed, half, first, backup, horizon, rng, change)
        assert worst >= D - 1e-6, (seed, first, backup, worst)
        assert worst >= D + slack - 1e-6  # the slack is a lower bound on the margin


def test_exact_observations_make_the_bound_the_true_separation() -> None:
    rng = np.random.default_rng(7)
    for _ in range(200):
        truth = _encounter(rng, 1, close=True)
        observation = _observe(truth, np.zeros(4))
        pairs = read_pairs(LAYOUT, observation)
        result = certified_assessment(pairs, 0.0, horizon_s=25, bounds=KAPPA, d_safe_m=D)
        for a in range(3):
            b = int(result.backup[0, a])
            true = true_min_separation(truth[0], truth[0][0], truth[1], a, b, 25)
            assert float(result.slack[0, a]) + D == pytest.approx(true, abs=1e-6)


def test_one_plan_must_clear_every_intruder() -> None:
    """Two intruders, each cleared by a different backup only: a per-intruder certificate
    would certify hold; one plan for both cannot."""
    own = (20.0, 0.0, 5000.0, 0.0)
    ahead = (330.0, 330.0, 20.0, -math.pi / 2)  # crosses at the point the own reaches in ~16 s
    behind = (-120.0, 0.0, 24.0, 0.0)          # closing from behind: decelerating is fatal
    stage = CertifiedSafetyFilter(0.0, horizon_s=25, layout=LAYOUT)
    alone = [stage.filter(rows(LAYOUT, [(own, [slot])]), torch.tensor([1]))[1].slack[0] for slot in (ahead, behind)]
    both = stage.filter(rows(LAYOUT, [(own, [ahead, behind])]), torch.tensor([1]))[1].slack[0]
    pairs = read_pairs(LAYOUT, rows(LAYOUT, [(own, [ahead, behind])]))
    plans = certified_assessment(pairs, 0.0, horizon_s=25, bounds=KAPPA, d_safe_m=D)
    per_intruder = torch.minimum(alone[0], alone[1])  # min over intruders of each one's best plan
    assert (both <= per_intruder + 1e-9).all()
    assert float(both[1]) < float(per_intruder[1])  # hold: each intruder has its own way out, not one
    assert int(plans.backup[0, 1]) in (0, 1, 2)


def test_uncertified_falls_back_to_the_largest_bound_and_is_reported() -> None:
    own = (20.0, 0.0, 5000.0, 0.0)
    head_on = (400.0, 0.0, 20.0, math.pi)  # head-on: no speed change avoids it
    observation = rows(LAYOUT, [(own, [head_on]), None])
    stage = CertifiedSafetyFilter(0.5, horizon_s=20, fallback="least_violating", layout=LAYOUT)
    action, report = stage.filter(observation, torch.tensor([0, 1]))
    slack = report.slack[0]
    assert (slack < 0).all() and len(set(slack.tolist())) == 3
    assert int(action[0]) == int(slack.argmax()) != 0  # the largest lower bound, not the policy's
    assert bool(report.infeasible[0]) and float(report.uncertified[0]) == 1.0
    assert float(report.uncertified[1]) == 0.0 and not bool(report.infeasible[1])  # inactive row
    nominal, report = CertifiedSafetyFilter(0.5, horizon_s=20, layout=LAYOUT).filter(observation, torch.tensor([0, 1]))
    assert int(nominal[0]) == 0 and bool(report.infeasible[0]) and not bool(report.overridden[0])  # default


def test_a_predictive_fallback_decides_exactly_the_uncertified_aircraft() -> None:
    """fallback="predictive" (a simplex): every certified aircraft flies what the certified
    filter alone gives it; every uncertified one what the predictive filter (at
    fallback_R_max) alone gives it, with that filter's slack reported; the uncertified flag
    is the certificate's; infeasible only where neither finds a way."""
    from uas_sep_env.stages import PredictiveSafetyFilter

    observation = random_rows(11, LAYOUT, batch=12, n=6)
    nominal = torch.randint(0, 3, observation.shape[:-1], generator=torch.Generator().manual_seed(3))
    plain = CertifiedSafetyFilter(1.0, horizon_s=20, layout=LAYOUT)
    simplex = CertifiedSafetyFilter(1.0, horizon_s=20, fallback="predictive", fallback_R_max=0.7, layout=LAYOUT)
    alone = PredictiveSafetyFilter(0.7, horizon_s=20, layout=LAYOUT)
    a_plain, r_plain = plain.filter(observation, nominal)
    a_simplex, r_simplex = simplex.filter(observation, nominal)
    a_alone, r_alone = alone.filter(observation, nominal)
    uncertified = r_plain.uncertified.bool()
    assert 0 < int(uncertified.sum()) < int(r_plain.active.sum())  # both kinds of aircraft occur
    assert torch.equal(r_simplex.uncertified, r_plain.uncertified)
    assert torch.equal(a_simplex[~uncertified], a_plain[~uncertified])
    assert torch.equal(a_simplex[uncertified], a_alone[uncertified])
    assert torch.equal(r_simplex.slack[uncertified], r_alone.slack[uncertified])
    assert torch.equal(r_simplex.slack[~uncertified], r_plain.slack[~uncertified])
    assert torch.equal(r_simplex.infeasible, uncertified & r_alone.infeasible)
    assert bool((a_simplex != a_plain).any())  # the fallback does change decisions
    with pytest.raises(ValueError, match="fallback"):
        CertifiedSafetyFilter(1.0, fallback="rule")
    with pytest.raises(ValueError, match="fallback_R_max"):
        CertifiedSafetyFilter(1.0, fallback="predictive", fallback_R_max=1.5)
    assert "fallback_R_max" not in plain.arguments() and simplex.arguments()["fallback_R_max"] == 0.7
    assert simplex.fresh().arguments() == simplex.arguments()


def test_recursive_feasibility_with_exact_observations_and_a_safe_horizon_end() -> None:
    """R_max = 0, constant-velocity intruders: when a plan (a, b) is certified and its horizon
    ends with no intruder closing, the tail (b, b) is certified one step later."""
    rng = np.random.default_rng(3)
    horizon, checked = 20, 0
    for _ in range(400):
        truth = _encounter(rng, 2, close=True)
        (own_speed, heading), intruders = truth
        for a, b, _ in _certified_plans(_observe(truth, np.zeros(7)), 0.0, horizon):
            if not _terminal_safe(own_speed, heading, intruders, a, b, horizon):
                continue
            v1 = min(max(own_speed + SPEED_STEP_MPS * (a - 1), MIN_SPEED_MPS), MAX_SPEED_MPS)
            d_i = v1 * np.array([math.cos(heading), math.sin(heading)])
            moved = [(e + s * math.cos(h) - d_i[0], n + s * math.sin(h) - d_i[1], s, h)
                     for e, n, s, h in intruders]
            tail = certified_assessment(read_pairs(LAYOUT, _observe(((v1, heading), moved), np.zeros(7))), 0.0,
                                        horizon_s=horizon, bounds=KAPPA, d_safe_m=D)
            assert float(tail.slack[0, b]) >= -1e-6
            checked += 1
    assert checked > 50


def _terminal_safe(own_speed: float, heading: float, intruders: list, a: int, b: int, horizon: int) -> bool:
    v = own_speed
    for k in range(horizon):
        v = min(max(v + SPEED_STEP_MPS * ((a if k == 0 else b) - 1), MIN_SPEED_MPS), MAX_SPEED_MPS)
    after = min(max(v + SPEED_STEP_MPS * (b - 1), MIN_SPEED_MPS), MAX_SPEED_MPS)
    if after != v:
        return False  # still changing speed at the horizon's end
    d_i = np.array([math.cos(heading), math.sin(heading)])
    for e, n, s, h in intruders:
        u = s * np.array([math.cos(h), math.sin(h)])
        vv, r = own_speed, -np.array([e, n])
        for k in range(horizon):
            vv = min(max(vv + SPEED_STEP_MPS * ((a if k == 0 else b) - 1), MIN_SPEED_MPS), MAX_SPEED_MPS)
            r = r + vv * d_i - u
        if float(r @ (v * d_i - u)) < 0:
            return False
    return True


def test_closed_loop_no_nmac_while_certified() -> None:
    """Three constant-velocity intruders converging on the own aircraft, observations degraded
    inside the box (random signs each step), a policy that always accelerates: in every step
    where the applied code was certified the true separation (continuous) stays >= D."""
    rng = np.random.default_rng(11)
    stage = CertifiedSafetyFilter(0.7, horizon_s=20, layout=LAYOUT)
    certified_steps = 0
    for _ in range(20):
        (own_speed, heading), intruders = _encounter(rng, 3, close=False)
        own_p = np.zeros(2)
        d_i = np.array([math.cos(heading), math.sin(heading)])
        p = [np.array([e, n]) for e, n, _, _ in intruders]
        u = [s * np.array([math.cos(h), math.sin(h)]) for _, _, s, h in intruders]
        v = own_speed
        for _ in range(60):
            truth = ((v, heading), [(*(p[k] - own_p), intruders[k][2], intruders[k][3]) for k in range(3)])
            errors = _bounds(0.7, 3) * rng.choice([-1.0, 1.0], 10)
            action, report = stage.filter(_observe(truth, errors), torch.tensor([2]))
            code = int(action[0])
            v = min(max(v + SPEED_STEP_MPS * (code - 1), MIN_SPEED_MPS), MAX_SPEED_MPS)
            step_min = min(_segment_min(own_p - p[k], v * d_i - u[k], 1.0) for k in range(3))
            if not bool(report.infeasible[0]):
                certified_steps += 1
                assert step_min >= D - 1e-6
            own_p = own_p + v * d_i
            p = [p[k] + u[k] for k in range(3)]
    assert certified_steps > 300


def test_registered_and_validated() -> None:
    stage = make_filter("certified", 0.5)
    assert isinstance(stage, CertifiedSafetyFilter) and stage.report_key == "certified"
    with pytest.raises(ValueError, match="kappa_heading_rad"):
        CertifiedSafetyFilter(0.5, bounds=GNSSBounds(kappa_heading_rad=0.1))
    with pytest.raises(ValueError, match="intruder_model"):
        CertifiedSafetyFilter(0.5, intruder_model="teleporting")
    with pytest.raises(ValueError):
        CertifiedSafetyFilter(0.5, horizon_s=0)
    with pytest.raises(ValueError):
        CertifiedSafetyFilter(1.5)


def test_in_the_environment_no_nmac_begins_in_a_certified_step() -> None:
    """The corollary on the simulator itself: adversarial degradation within the bound
    (R = R_max = 0.5), every aircraft commanding random codes through the filter
    (``"one_change"``: the other aircraft's speed change is covered). No aircraft whose
    applied code was certified, and which flew straight through the step (no waypoint turn
    for it or anyone near), starts an NMAC in that step."""
    from torchrl.envs import Compose, TransformedEnv

    from uas_sep_env import UASSepTorchEnv
    from uas_sep_env.keys import ACTION_KEY
    from uas_sep_env.stages import make_threat
    from uas_sep_env.stages.torchrl import StageTransform

    torch.set_num_threads(1)
    base = UASSepTorchEnv(num_envs=6, seed=5, validate_actions=False)
    env = TransformedEnv(base, Compose(StageTransform(make_threat("adversarial", 0.5)),
                                       StageTransform(CertifiedSafetyFilter(0.5, horizon_s=20,
                                                                            intruder_model="one_change"))))
    td = env.reset()
    rng = torch.Generator().manual_seed(1)
    certified_nmacs = nmacs = certified = 0
    with torch.inference_mode():
        for _ in range(400):
            before = base.airspace.heading_rad.clone()
            td[ACTION_KEY] = torch.randint(0, 3, (6, base.n_flights), generator=rng)
            out = env.step(td)
            nxt = out["next"]
            was_certified = (~nxt["agents", "info", "certified", "infeasible"].squeeze(-1)
                             & out["agents", "active"].reshape(6, -1))
            turned = (base.airspace.heading_rad - before).abs() > 1e-6
            for b, i, j in base.airspace.last_nmac.pairs.tolist():  # each new NMAC: (batch row, i, j)
                nmacs += 1
                straight = not (bool(turned[b, i]) or bool(turned[b, j]))
                certified_nmacs += int(straight and (bool(was_certified[b, i]) or bool(was_certified[b, j])))
            certified += int(was_certified.sum())
            td = env.step_mdp(out)
    assert nmacs > 0 and certified > 10_000  # random codes in dense traffic do collide
    assert certified_nmacs == 0


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31), r_max=st.sampled_from([0.3, 0.7, 1.0]), share=st.floats(0.0, 1.0))
def test_per_aircraft_bounds_at_r_max_equal_the_uniform_ones_and_tighter_ones_certify_more(
        seed: int, r_max: float, share: float) -> None:
    rng = np.random.default_rng(seed)
    truth = _encounter(rng, 2, close=True)
    pairs = read_pairs(LAYOUT, _observe(truth, np.zeros(7)))
    uniform = certified_assessment(pairs, r_max, horizon_s=20, bounds=KAPPA, d_safe_m=D).slack
    own, intruder = torch.full((1, 1), r_max, dtype=torch.float64), torch.full((1, 1, K), r_max, dtype=torch.float64)
    same = certified_assessment(pairs, r_max, horizon_s=20, bounds=KAPPA, d_safe_m=D, own_R_max=own,
                                intruder_R_max=intruder).slack
    assert torch.allclose(same, uniform, rtol=0.0, atol=1e-9)
    tighter = certified_assessment(pairs, r_max, horizon_s=20, bounds=KAPPA, d_safe_m=D, own_R_max=own * share,
                                   intruder_R_max=intruder * share).slack
    assert (tighter >= uniform - 1e-9).all()  # a smaller box only raises the bound


def test_accuracy_bounds_follow_what_each_aircraft_broadcasts() -> None:
    """``aircraft_bounds="accuracy"``: an intruder broadcasting a 6 m accuracy gets a box
    R = 0.1 instead of R_max = 1, so the certificate is tighter (larger slack)."""
    own = (20.0, 0.0, 5000.0, 0.0)
    observation = rows(LAYOUT, [(own, [(400.0, 100.0, 20.0, math.pi)]), ((20.0, math.pi, 5000.0, 0.0), [])])
    ids = torch.tensor([[1, -1, -1], [-1, -1, -1]])
    codes = torch.tensor([1, 1])
    wide = CertifiedSafetyFilter(1.0, layout=LAYOUT).filter(observation, codes)[1].slack[0]
    accurate = {"accuracy_m": torch.tensor([6.0, 6.0])}
    tight = CertifiedSafetyFilter(1.0, aircraft_bounds="accuracy", layout=LAYOUT).filter(
        observation, codes, intruder_ids=ids, remote_id=accurate)[1].slack[0]
    assert (tight > wide + 100.0).all()  # e_p drops from 170 m to 17 m
    unknown = {"accuracy_m": torch.tensor([math.inf, math.inf])}
    same = CertifiedSafetyFilter(1.0, aircraft_bounds="accuracy", layout=LAYOUT).filter(
        observation, codes, intruder_ids=ids, remote_id=unknown)[1].slack[0]
    assert torch.allclose(same, wide)  # an unknown accuracy falls back to R_max


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("seed", range(4))
def test_error_radii_of_one_rate_equal_those_of_the_same_rate_per_aircraft_bit_for_bit(seed: int,
                                                                                      dtype: torch.dtype) -> None:
    """A rate shared by every pair is computed on numbers, per-aircraft rates on tensors: the
    same roundings (the rate rounded to the rows' dtype, then float64), so the same radii."""
    o = random_rows(seed, LAYOUT, batch=3, n=5, dtype=dtype)
    pairs = read_pairs(LAYOUT, o)
    assert pairs.row.shape[0] > 0
    for r_max in (0.7, 1.0 / 3.0, torch.tensor(0.45)):
        own = torch.full(o.shape[:-1], float(r_max), dtype=torch.float64)
        intruder = torch.full((*o.shape[:-1], K), float(r_max), dtype=torch.float64)
        for change in (0.0, SPEED_STEP_MPS):
            shared = plan_errors(pairs, r_max, KAPPA, intruder_change_mps=change)
            per_aircraft = plan_errors(pairs, r_max, KAPPA, own, intruder, change)
            assert np.array_equal(shared.position_m, per_aircraft.position_m)
            assert np.array_equal(shared.speed_mps, per_aircraft.speed_mps)
            assert shared.position_m.dtype == np.float64 and shared.position_m.shape == (pairs.row.shape[0],)
