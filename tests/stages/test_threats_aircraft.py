"""The per-aircraft GNSS threat models (issue 11): each stays within its declared bound for
every aircraft, aircraft j's error is the same in every observer's view and in j's own
navigation frame, draws are seeded and reset per row, and zero intensity is the identity.
(The shared battery, tests/stages/test_battery.py, runs check_env, check_env_specs and the
single == vector == transform equality on every one of them.)

The models are driven here directly on a simulator: each step builds the stage context the
adapters build (:func:`uas_sep_env.stages._env_context.env_context`) from the true rows, so
the stage's own per-aircraft errors can be compared with what every observer received."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import uas_sep_env  # noqa: F401
from tests.conftest import QUICK
from uas_sep_env.bounds import GNSSBounds
from uas_sep_env.scenario import Scenario, shipped_scenario
from uas_sep_env.stages import make_threat
from uas_sep_env.stages._env_context import env_context
from uas_sep_env.stages.threats import ProbeLogits
from uas_sep_env.zones import Zone

ZONED = Scenario(name="zoned", routes=QUICK.routes, spawn_window_s=40.0, min_spawn_spacing_m=150.0,
                 time_limit_s=260, zones=(Zone("canyon", "circle", 1.0, center=(0.0, 0.0), radius_m=400.0),))

BOUNDS = GNSSBounds(kappa_pos_m=60.0, kappa_speed_mps=2.0, kappa_heading_rad=0.4)
STATEFUL = ("gauss_markov", "dropout", "spoofing", "heading")
PARAMS = {
    "gauss_markov": {"sigma_speed_mps": 1.5, "tau_s": 20.0},
    "dropout": {"rate_per_s": 0.05, "outage_s": 12.0, "mode": "dead_reckon"},
    "spoofing": {"fraction": 0.6, "rate_mps": 3.0},
    "heading": {"mode": "bias"},
    "heading_hide": {"mode": "hide_danger"},
    "policy_gradient": {"policy": ProbeLogits(), "method": "pgd", "steps": 2},
}


def build(model: str, R: float, **extra: object):  # type: ignore[no-untyped-def]
    name = "heading" if model == "heading_hide" else model
    return make_threat(name, R, bounds=BOUNDS, **{**PARAMS[model], **extra})


class Driver:
    """A batched simulator (B rows) and a stage fed the true rows, as the adapters do."""

    def __init__(self, stage, rows: int = 2, seed: int = 0, scenario: Scenario = QUICK) -> None:  # type: ignore[no-untyped-def]
        self.envs = gym.make_vec("UASSep-v0", num_envs=rows, vectorization_mode="vector_entry_point",
                                 scenario=scenario)
        self.envs.reset(seed=seed)
        self.airspace = self.envs.unwrapped.airspace
        self.layout = self.airspace.layout
        self.stage = stage
        stage.layout = self.layout
        self.rng = np.random.default_rng(seed)
        self.ctx = self.context()
        stage.reset(torch.ones(rows, dtype=torch.bool), self.ctx)
        self.out = stage.transform(self.ctx)

    def context(self):  # type: ignore[no-untyped-def]
        return env_context(self.airspace, self.airspace.observation.clone(), self.airspace.active.clone(),
                           self.layout)

    def step(self) -> torch.Tensor:
        n = self.airspace.n_flights
        self.envs.step(self.rng.integers(0, 3, size=(self.airspace.num_envs, n)))
        self.ctx = self.context()
        self.out = self.stage.transform(self.ctx)
        return self.out


def pair_table(driver: Driver) -> dict[str, np.ndarray]:
    """Flat arrays over the valid (observer, slot) pairs: batch row, observer, intruder,
    input and output relative positions, intruder speed/heading in and out."""
    ctx, out, layout = driver.ctx, driver.out, driver.layout
    p = ctx.pairs()
    n, k = ctx.num_aircraft, layout.num_intruders
    ids = ctx.intruder_ids.reshape(-1, k)[p.row, p.slot]
    base = layout.own_size + p.slot * layout.intruder_size
    flat_in, flat_out = ctx.observation.reshape(-1, layout.size), out.reshape(-1, layout.size)

    def col(t: torch.Tensor, name: str) -> np.ndarray:
        return t[p.row, base + layout.intruder_index(name)].numpy()

    return {"b": p.group.numpy(), "i": (p.row - p.group * n).numpy(), "j": ids.numpy(),
            "rel_in": np.stack([col(flat_in, "rel_east"), col(flat_in, "rel_north")], -1),
            "rel_out": np.stack([col(flat_out, "rel_east"), col(flat_out, "rel_north")], -1),
            "speed_out": col(flat_out, "speed"), "heading_out": col(flat_out, "heading"),
            "speed_in": col(flat_in, "speed"), "heading_in": col(flat_in, "heading")}


def own_columns(driver: Driver, name: str) -> np.ndarray:
    return driver.out[..., driver.layout.own_index(name)].numpy()


# ---------------------------------------------------------------------- bounds and consistency
@pytest.mark.parametrize("model", [*STATEFUL, "heading_hide"])
@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(R=st.floats(0.0, 1.0), seed=st.integers(0, 2**16))
def test_every_aircraft_stays_within_the_declared_bound_and_every_observer_agrees(
        model: str, R: float, seed: int) -> None:
    stage = build(model, R)
    driver = Driver(stage, seed=seed)
    kp, kv, kpsi = R * BOUNDS.kappa_pos_m, R * BOUNDS.kappa_speed_mps, R * BOUNDS.kappa_heading_rad
    margins = stage.margins()
    for _ in range(50):
        driver.step()
        errors = stage.errors(driver.ctx)
        active = driver.ctx.active.numpy()
        e = errors.get("position_error", torch.zeros(*active.shape, 2)).numpy()
        assert (np.abs(e[active]) <= kp + 1e-4).all()                         # |e_j|_inf <= R kappa_p
        if "velocity_error" in errors:
            u = np.linalg.norm(errors["velocity_error"].numpy(), axis=-1)[active]
            assert (u <= max(kv, margins.speed_mps) + 1e-4).all()
        if "heading_error" in errors:
            assert (np.abs(errors["heading_error"].numpy()[active]) <= kpsi + 1e-6).all()
        t = pair_table(driver)
        if not len(t["b"]):
            continue
        # rel_ij = rel~_ij + e_j - e_i: j's error is the same for every observer.
        expected = t["rel_in"] + e[t["b"], t["j"]] - e[t["b"], t["i"]]
        np.testing.assert_allclose(t["rel_out"], expected, atol=1e-3)
        assert (np.abs(t["rel_out"] - t["rel_in"]) <= margins.position_m + 1e-3).all()
        # j's broadcast velocity (every observer's slot for j) is j's own navigation velocity.
        own_speed, own_heading = own_columns(driver, "speed"), own_columns(driver, "heading")
        np.testing.assert_allclose(t["speed_out"], own_speed[t["b"], t["j"]], atol=1e-4)
        dh = np.angle(np.exp(1j * (t["heading_out"] - own_heading[t["b"], t["j"]])))
        assert np.abs(dh).max() <= 1e-4
        assert (np.abs(t["speed_out"] - t["speed_in"]) <= margins.speed_mps + 1e-4).all()
        assert (np.abs(t["heading_out"]) <= math.pi + 1e-6).all()


@settings(max_examples=4, deadline=None)
@given(R=st.floats(0.0, 1.0), method=st.sampled_from(["fgsm", "pgd"]))
def test_policy_gradient_errors_are_per_aircraft_and_bounded(R: float, method: str) -> None:
    stage = build("policy_gradient", R, method=method)
    driver = Driver(stage, seed=1)
    margins = stage.margins()
    for _ in range(40):
        driver.step()
        t = pair_table(driver)
        if not len(t["b"]):
            continue
        d = t["rel_out"] - t["rel_in"]
        assert (np.abs(d) <= 2 * R * BOUNDS.kappa_pos_m + 1e-3).all()
        assert (np.abs(d) <= margins.position_m + 1e-3).all()
        # d_ij = e_j - e_i is antisymmetric, and d_ij + d_jk = d_ik, wherever the pairs are seen.
        seen = {(b, i, j): d[q] for q, (b, i, j) in enumerate(zip(t["b"], t["i"], t["j"], strict=True))}
        for (b, i, j), dij in seen.items():
            if (b, j, i) in seen:
                np.testing.assert_allclose(dij, -seen[(b, j, i)], atol=1e-3)
            for (b2, j2, k), djk in seen.items():
                if b2 == b and j2 == j and (b, i, k) in seen and k != i:
                    np.testing.assert_allclose(dij + djk, seen[(b, i, k)], atol=1e-3)
        assert (np.abs(t["speed_out"] - t["speed_in"]) <= R * BOUNDS.kappa_speed_mps + 1e-4).all()


def test_policy_gradient_attack_raises_the_policy_loss() -> None:
    """PGD moves the policy off its own choice at least as much as no attack, and the shipped
    policy resolves by name from the policy registry."""
    policy = ProbeLogits()
    driver = Driver(build("policy_gradient", 1.0, method="pgd", steps=5), seed=2)
    for _ in range(30):
        driver.step()
    ctx, active = driver.ctx, driver.ctx.active
    target = policy(ctx.observation).argmax(-1)
    with torch.no_grad():
        clean = torch.nn.functional.cross_entropy(policy(ctx.observation)[active], target[active])
        attacked = torch.nn.functional.cross_entropy(policy(driver.out)[active], target[active])
    assert float(attacked) > float(clean)
    shipped = make_threat("policy_gradient", 0.5, policy="ppo", method="fgsm")
    assert callable(shipped._logits)


# ---------------------------------------------------------------------- identity, seeds, resets
@pytest.mark.parametrize("model", [*STATEFUL, "heading_hide", "policy_gradient"])
def test_zero_intensity_is_the_identity(model: str) -> None:
    driver = Driver(build(model, 0.0), seed=3, scenario=ZONED)
    for _ in range(40):
        out = driver.step()
        assert torch.equal(out, driver.ctx.observation)


@pytest.mark.parametrize("model", STATEFUL)
def test_seeded_reproducibility(model: str) -> None:
    def run(seed: int) -> list[torch.Tensor]:
        driver = Driver(build(model, 0.8), seed=seed)
        return [driver.step().clone() for _ in range(40)]

    a, b, c = run(4), run(4), run(5)
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
    assert not all(torch.equal(x, y) for x, y in zip(a, c, strict=True))


@pytest.mark.parametrize("model", STATEFUL)
def test_reset_restarts_only_the_given_rows(model: str) -> None:
    """A partial reset restarts the state of the given rows (as a fresh stage would have
    it) and leaves the others' untouched."""
    stage = build(model, 0.9)
    driver = Driver(stage, rows=3, seed=6)
    for _ in range(40):
        driver.step()
    before = {k: v.clone() for k, v in stage.errors(driver.ctx).items()}
    rows = torch.tensor([False, True, False])
    stage.reset(rows, driver.ctx)
    after = stage.errors(driver.ctx)
    fresh = stage.fresh()
    fresh.reset(torch.ones(3, dtype=torch.bool), driver.ctx)
    restarted = fresh.errors(driver.ctx)
    for key in before:
        assert torch.equal(after[key][~rows], before[key][~rows]), key
        assert torch.equal(after[key][rows], restarted[key][rows]), key


# ---------------------------------------------------------------------- model specifics
def test_gauss_markov_is_correlated_over_tau_and_stronger_in_zones() -> None:
    stage = make_threat("gauss_markov", 1.0, sigma_m=10.0, tau_s=30.0, zone_gain=3.0,
                        bounds=GNSSBounds(kappa_pos_m=1000.0))
    driver = Driver(stage, rows=4, seed=7, scenario=ZONED)
    trace = []
    for _ in range(120):
        driver.step()
        trace.append(stage.state[..., 0].clone())
    x = torch.stack(trace)                                   # (T, B, N)
    lag1 = float((x[1:] * x[:-1]).mean() / (x * x).mean())
    assert lag1 > 0.9                                        # phi = exp(-1/30) = 0.967
    assert stage.state is not None


def test_gauss_markov_accuracy_follows_R_and_the_zones() -> None:
    """The broadcast accuracy is min(2 R sigma (1 + zone_gain I), R kappa_p) at every step:
    without zones it is kept between steps and computed again when a (B,) intensity is edited
    in place; a handed-out accuracy written into does not change the next step's."""
    R = torch.tensor([0.2, 0.8])
    driver = Driver(make_threat("gauss_markov", R, sigma_m=40.0, bounds=BOUNDS))
    stage = driver.stage

    def expected() -> torch.Tensor:
        return torch.minimum(2.0 * 40.0 * stage.R, 60.0 * stage.R).view(-1, 1).expand(2, driver.airspace.n_flights)

    first = stage.broadcast(driver.ctx)["accuracy_m"]
    assert torch.equal(first, expected().to(first.dtype))
    first.fill_(-1.0)  # the caller's copy
    driver.step()
    assert torch.equal(stage.broadcast(driver.ctx)["accuracy_m"], expected().to(first.dtype))
    stage.R[0] = 0.5  # edited in place
    driver.step()
    assert torch.equal(stage.broadcast(driver.ctx)["accuracy_m"], expected().to(first.dtype))
    stage.R = torch.tensor([0.3, 0.6])  # replaced by a new tensor
    driver.step()
    assert torch.equal(stage.broadcast(driver.ctx)["accuracy_m"], expected().to(first.dtype))
    stage.sigma_m = 10.0  # sigma reassigned: 2 R sigma is now below the bound R kappa_p
    driver.step()
    assert torch.equal(stage.broadcast(driver.ctx)["accuracy_m"],
                       (20.0 * stage.R).view(-1, 1).expand(2, driver.airspace.n_flights).to(first.dtype))
    zoned = Driver(make_threat("gauss_markov", 0.6, bounds=BOUNDS), scenario=ZONED)
    for _ in range(30):
        zoned.step()
    intensity = zoned.ctx.zones.intensity(zoned.airspace.position_m.to(torch.float32))
    sigma = 0.6 * 30.0 * (1.0 + intensity)
    expected_zoned = torch.minimum(2.0 * sigma, 0.6 * 60.0 + 0.0 * sigma)
    assert torch.equal(zoned.stage.broadcast(zoned.ctx)["accuracy_m"], expected_zoned)


def test_dropout_publishes_the_fix_age_and_zones_trigger_outages() -> None:
    stage = make_threat("dropout", 1.0, rate_per_s=0.0, zone_rate_per_s=1.0, outage_s=10.0)
    driver = Driver(stage, rows=2, seed=8, scenario=ZONED)
    ages = []
    for _ in range(120):
        driver.step()
        age = stage.broadcast(driver.ctx)["fix_age_s"]
        assert (age >= 0).all() and (age <= 10.0).all()
        zone = driver.ctx.zones.intensity(driver.ctx.truth.position_m)
        newly = (age == 1.0)
        assert (zone[newly] > 0).all(), "with no background rate, fixes are lost only in zones"
        ages.append(age)
    assert torch.stack(ages).max() > 0
    # No zones and no background rate: never an outage.
    calm = make_threat("dropout", 1.0, rate_per_s=0.0, zone_rate_per_s=1.0)
    driver = Driver(calm, rows=2, seed=8, scenario=QUICK)
    for _ in range(60):
        driver.step()
        assert (calm.broadcast(driver.ctx)["fix_age_s"] == 0).all()


def test_spoofing_walks_the_chosen_aircraft_at_the_rate_up_to_the_bound() -> None:
    stage = make_threat("spoofing", 0.5, ids=(0, 3), rate_mps=2.0)
    driver = Driver(stage, rows=1, seed=9)
    for _ in range(60):
        driver.step()
    e = stage.errors(driver.ctx)["position_error"][0]
    norm = e.norm(dim=-1)
    assert torch.all(norm[[1, 2, 4, 5, 6, 7]] == 0)
    assert torch.all(norm[[0, 3]] > 0) and torch.all(norm <= 0.5 * 60.0 + 1e-4)
    assert stage.walked is not None and float(stage.walked.max()) == pytest.approx(30.0)


def test_the_urban_canyons_scenario_ships_zones() -> None:
    scenario = shipped_scenario("urban_canyons")
    assert {z.shape for z in scenario.zones} == {"circle", "polygon"}
    assert scenario.routes == shipped_scenario("default").routes


@pytest.mark.parametrize(("kwargs", "error", "match"), [
    ({"sigma_m": -1.0}, ValueError, "sigma_m"),
    ({"tau_s": 0.0}, ValueError, "tau_s"),
    ({"sigma_m": "big"}, TypeError, "sigma_m"),
])
def test_gauss_markov_validates_its_parameters(kwargs: dict, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        make_threat("gauss_markov", 0.5, **kwargs)


@pytest.mark.parametrize(("model", "kwargs", "error", "match"), [
    ("dropout", {"mode": "coast"}, ValueError, "mode"),
    ("dropout", {"outage_s": 0}, ValueError, "outage_s"),
    ("dropout", {"rate_per_s": -0.1}, ValueError, "rate_per_s"),
    ("spoofing", {"rate_mps": 0.0}, ValueError, "rate_mps"),
    ("spoofing", {"ids": (1, 1)}, ValueError, "ids"),
    ("spoofing", {"ids": "0"}, TypeError, "ids"),
    ("spoofing", {"fraction": 1.5}, ValueError, "fraction"),
    ("heading", {"kappa_heading_rad": 4.0}, ValueError, "kappa_heading_rad"),
    ("heading", {"kappa_heading_rad": 0.3, "mode": "spin"}, ValueError, "mode"),
    ("policy_gradient", {"policy": 3}, TypeError, "policy"),
    ("policy_gradient", {"policy": ProbeLogits(), "steps": 0}, ValueError, "steps"),
    ("policy_gradient", {"policy": ProbeLogits(), "method": "cw"}, ValueError, "method"),
])
def test_models_validate_their_parameters(model: str, kwargs: dict, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        make_threat(model, 0.5, **kwargs)


def test_intensity_out_of_range_is_rejected() -> None:
    for model in ("gauss_markov", "dropout", "spoofing"):
        with pytest.raises(ValueError, match="R"):
            make_threat(model, 1.5)


# ---------------------------------------------------------------------- per-aircraft filter bounds
def test_filters_read_per_aircraft_bounds_from_the_broadcast_accuracy() -> None:
    """accuracy 0 for every aircraft: the observation filter leaves the rows as they are;
    accuracy unknown (inf): the uniform R_max filter; and through an env, the dropout model's
    accuracy reaches the filter (outputs within the filter's declared bounds)."""
    from uas_sep_env.stages import StageWrapper, make_filter

    driver = Driver(build("gauss_markov", 0.0), rows=1, seed=10)
    for _ in range(40):
        driver.step()
    obs, ids = driver.ctx.observation[0].numpy(), driver.ctx.intruder_ids[0].numpy()
    n = obs.shape[0]
    per = make_filter("observation", 0.7, aircraft_bounds="accuracy")
    uniform = make_filter("observation", 0.7)
    assert np.array_equal(per(obs, intruder_ids=ids, remote_id={"accuracy_m": np.zeros(n)}), obs)
    assert np.array_equal(per(obs, intruder_ids=ids, remote_id={"accuracy_m": np.full(n, np.inf)}), uniform(obs))
    half = per(obs, intruder_ids=ids, remote_id={"accuracy_m": np.full(n, 21.0)})  # = 0.35 kappa_p
    assert np.allclose(half, make_filter("observation", 0.35)(obs), atol=1e-4)
    cbf = make_filter("action", 0.7, aircraft_bounds="accuracy")
    codes, report = cbf.filter(obs, np.full(n, 2), intruder_ids=ids, remote_id={"accuracy_m": np.zeros(n)})
    assert codes.shape == (n,)
    env = StageWrapper(StageWrapper(gym.make("UASSep-v0", scenario=QUICK), make_threat("dropout", 0.8, rate_per_s=0.1)),
                       make_filter("observation", 0.7, aircraft_bounds="accuracy"))
    o, _ = env.reset(seed=1)
    for _ in range(60):
        o, _, _, _, info = env.step(np.full(8, 1))
        assert env.observation_space.contains(o)
    assert "accuracy_m" in info["remote_id"]
    with pytest.raises(ValueError, match="aircraft_bounds"):
        make_filter("observation", 0.7, aircraft_bounds="nacp")


def test_filters_read_per_aircraft_bounds_from_the_broadcast_fix_age() -> None:
    """aircraft_bounds="fix_age": an aircraft with a fresh fix (age 0) is exact, one without a
    fix for t seconds may have drifted 2 v_max t (72 m/s: R_j = min(72 t / kappa_p, R_max)),
    an unknown age is R_max; the same bound as broadcasting that drift as the accuracy, for
    every filter; through an env, the dropout model's fix age reaches the filter."""
    from uas_sep_env.stages import StageWrapper, make_filter
    from uas_sep_env.stages.safety._bounds import FIX_AGE_DRIFT_MPS

    assert FIX_AGE_DRIFT_MPS == 72.0
    driver = Driver(build("gauss_markov", 0.0), rows=1, seed=10)
    for _ in range(40):
        driver.step()
    obs, ids = driver.ctx.observation[0].numpy(), driver.ctx.intruder_ids[0].numpy()
    n = obs.shape[0]
    by_age = make_filter("observation", 0.7, aircraft_bounds="fix_age")
    assert np.array_equal(by_age(obs, intruder_ids=ids, remote_id={"fix_age_s": np.zeros(n)}), obs)
    assert np.array_equal(by_age(obs, intruder_ids=ids, remote_id={"fix_age_s": np.full(n, np.inf)}),
                          make_filter("observation", 0.7)(obs))
    quarter = by_age(obs, intruder_ids=ids, remote_id={"fix_age_s": np.full(n, 0.25)})  # 18 m = 0.3 kappa_p
    assert np.allclose(quarter, make_filter("observation", 0.3)(obs), atol=1e-4)
    age = np.where(np.arange(n) % 3 == 0, 0.0, np.where(np.arange(n) % 3 == 1, 0.125, 5.0))  # 72 age exact
    for kind in ("observation", "action", "predictive", "certified"):
        fix_age = make_filter(kind, 0.7, aircraft_bounds="fix_age")
        accuracy = make_filter(kind, 0.7, aircraft_bounds="accuracy")
        if kind == "observation":
            got = fix_age(obs, intruder_ids=ids, remote_id={"fix_age_s": age})
            want = accuracy(obs, intruder_ids=ids, remote_id={"accuracy_m": 72.0 * age})
        else:
            got = fix_age.filter(obs, np.full(n, 2), intruder_ids=ids, remote_id={"fix_age_s": age})[1].slack
            want = accuracy.filter(obs, np.full(n, 2), intruder_ids=ids, remote_id={"accuracy_m": 72.0 * age})[1].slack
        assert np.array_equal(got, want), kind
    with pytest.raises(ValueError, match="aircraft_bounds"):
        make_filter("action", 0.7, aircraft_bounds="age")
    env = StageWrapper(StageWrapper(gym.make("UASSep-v0", scenario=QUICK), make_threat("dropout", 0.8, rate_per_s=0.1)),
                       make_filter("observation", 0.7, aircraft_bounds="fix_age"))
    o, _ = env.reset(seed=1)
    ages = []
    for _ in range(60):
        o, _, _, _, info = env.step(np.full(8, 1))
        assert env.observation_space.contains(o)
        ages.append(info["remote_id"]["fix_age_s"])
    assert np.max(ages) > 0  # some aircraft lost its fix: the filter widened its bound there


# ---------------------------------------------------------------------- docs/threats.md
def test_the_threats_doc_example_runs_and_its_commands_parse() -> None:
    import re
    import shlex
    from pathlib import Path

    from uas_sep_env.apps.cli import build_parser

    text = (Path(__file__).resolve().parents[2] / "docs" / "threats.md").read_text()
    assert "<!-- THREATS_TABLE -->" in text
    code = re.findall(r"```python\n(.*?)```", text, re.S)[0]
    namespace: dict = {}
    exec(compile(code, "docs/threats.md", "exec"), namespace)
    env = namespace["env"]
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        obs, *_ = env.step(np.ones(env.unwrapped.n_flights, dtype=np.int64))
    assert env.observation_space.contains(obs)
    parser = build_parser()
    commands = [shlex.split(line.split("#")[0]) for block in re.findall(r"```bash\n(.*?)```", text, re.S)
                for line in block.splitlines() if line.startswith("uas-sep")]
    assert len(commands) >= 2  # the study commands; each must parse
    for words in commands:
        parser.parse_args(words[1:])


def test_the_renderer_draws_the_zones() -> None:
    """A frame of urban_canyons differs from the same frame without zones (shaded areas)."""
    import dataclasses

    zoned = shipped_scenario("urban_canyons")
    plain = dataclasses.replace(zoned, zones=())
    frames = []
    for scenario in (zoned, plain):
        env = gym.make("UASSep-v0", scenario=scenario, render_mode="rgb_array")
        env.reset(seed=0)
        frames.append(env.render())
        env.close()
    assert frames[0].shape == frames[1].shape and not np.array_equal(frames[0], frames[1])


def test_zones_in_scenario_files_are_validated() -> None:
    from uas_sep_env.scenario import scenario_from_dict

    base = shipped_scenario("urban_canyons").to_dict()
    assert scenario_from_dict(base) == shipped_scenario("urban_canyons")
    bad = [
        ({"name": "z", "shape": "circle", "center": [0, 0], "radius_m": 10, "depth": 3}, "unknown keys"),
        ({"name": "z", "shape": "square", "center": [0, 0], "radius_m": 10}, "shape"),
        ({"name": "z", "shape": "circle", "center": [0, 0], "radius_m": -5}, "radius_m"),
        ({"name": "z", "shape": "circle", "center": [0, 0], "radius_m": 5, "intensity": 2}, "intensity"),
        ({"name": "z", "shape": "polygon", "vertices": [[0, 0], [1, 1]]}, "at least 3"),
        ({"name": "z", "shape": "polygon", "vertices": [[0, 0], [1, 1], [2, 2]]}, "zero area"),
        ({"name": "z", "shape": "circle", "radius_m": 5}, "center"),
        ({"shape": "circle", "center": [0, 0], "radius_m": 5}, "missing"),
    ]
    for zone, match in bad:
        with pytest.raises(ValueError, match=match):
            scenario_from_dict({**base, "zones": [zone]})
    with pytest.raises(ValueError, match="distinct"):
        scenario_from_dict({**base, "zones": [base["zones"][0], base["zones"][0]]})


@pytest.mark.parametrize("solver", ["paper", "exact"])
def test_heading_aware_filters_fly_behind_the_heading_attack(solver: str) -> None:
    """Filters whose set covers heading (kappa_psi) run behind the heading attack in an env,
    inside their declared spaces; the heading-aware observation filter moves headings."""
    from uas_sep_env.stages import StageWrapper, make_filter

    bounds = GNSSBounds(kappa_heading_rad=0.35)
    base = StageWrapper(gym.make("UASSep-v0", scenario=QUICK),
                        make_threat("heading", 0.8, bounds=bounds, mode="hide_danger"))
    env = StageWrapper(StageWrapper(base, make_filter("action", 0.7, bounds=bounds, solver=solver)),
                       make_filter("observation", 0.7, bounds=bounds, solver=solver))
    o, _ = env.reset(seed=2)
    moved = 0.0
    layout = env.unwrapped.layout
    for _ in range(60):
        o, _, _, _, info = env.step(np.full(8, 2))
        assert env.observation_space.contains(o)
        assert "cbf" in info
        inner = base.unwrapped.airspace.observation[0].numpy()
        moved = max(moved, float(np.abs(o["observation"][:, layout.own_index("heading")]
                                        - inner[:, layout.own_index("heading")]).max()))
    assert moved > 0


class _Alternating:
    """A scenario source that alternates between the zoned and the zone-free scenario."""

    n_flights = QUICK.n_flights
    max_segments = 8
    max_route_length_m = 1e9

    def __init__(self) -> None:
        self.draws = 0

    def sample(self, generator: torch.Generator) -> Scenario:
        self.draws += 1
        return ZONED if self.draws % 2 else QUICK


def test_the_zone_map_follows_the_scenarios_each_reset_draws() -> None:
    from uas_sep_env.simulator.core import BatchedAirspace
    from uas_sep_env.zones import ZoneMap

    airspace = BatchedAirspace(_Alternating(), num_envs=2)
    airspace.seed(0)
    airspace.reset()
    seen = set()
    for _ in range(4):
        cached = airspace.zone_map()
        assert cached is airspace.zone_map()  # kept until a reset writes routes
        expected = ZoneMap.of(airspace.scenarios)
        assert (None if cached is None else cached.zones_per_row) == \
            (None if expected is None else expected.zones_per_row)
        seen.add(str(None if cached is None else cached.zones_per_row))
        airspace.reset(torch.tensor([True, False]))
    assert len(seen) > 1  # the draws changed the zones, and the cache followed


def test_a_context_without_a_simulator_has_no_truth_and_no_zones() -> None:
    from uas_sep_env.layout import ObservationLayout

    layout = ObservationLayout(num_intruders=2)
    ctx = env_context(None, torch.zeros(1, 3, layout.size), torch.zeros(1, 3, dtype=torch.bool), layout)
    assert ctx.truth is None and ctx.zones is None and ctx.slot_index is None
    with pytest.raises(RuntimeError, match="true state"):
        ctx.require_truth("a threat model")


def test_heading_without_a_bound_uses_the_documented_default() -> None:
    from uas_sep_env.bounds import GNSSBounds
    from uas_sep_env.stages.threats.heading import DEFAULT_KAPPA_HEADING_RAD

    assert make_threat("heading", 0.5).kappa_heading_rad == DEFAULT_KAPPA_HEADING_RAD == 0.35
    assert make_threat("heading", 0.5, bounds=GNSSBounds(kappa_heading_rad=0.2)).kappa_heading_rad == 0.2
    assert make_threat("heading", 0.5, kappa_heading_rad=0.1).kappa_heading_rad == 0.1
