"""The fused pair kernels (``kernel="fused"``) equal the torch functions (``kernel="torch"``)
exactly: adversarial degradation (both adversaries), R-contamination, the paper's worst case
and observation filter, the CBF slack and the action choice, on random rows in float32 and
float64 with number, 0-d and per-row parameters, on edge values (zero components, ties, NaN),
and over whole episodes of the wrapper stacks; plus the kernel choice's validation, the
fallback without numba and the output buffers' safety."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from filter_cases import random_rows
from hypothesis import given, settings
from hypothesis import strategies as st
from uas_sep_env.wrappers import CBFActionFilter, GNSSDegradation, ObservationFilter

import uas_sep_env  # noqa: F401  (registers UASSep-v0)
from uas_sep_env.filters import fused, pair_kernel
from uas_sep_env.filters.cbf import cbf_assessment, cbf_filter, decide_codes, select_action
from uas_sep_env.filters.degradation import (
    adversarial_observation,
    contaminated_observation,
    uniform_observation,
)
from uas_sep_env.filters.pairs import SlotIndex, read_pairs, spare_copy
from uas_sep_env.filters.worst_case import worst_case_observation
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.rng import combine

pytestmark = pytest.mark.skipif(not pair_kernel.AVAILABLE, reason="numba not installed")

LAYOUT = ObservationLayout(num_intruders=4)


def _same(a: torch.Tensor, b: torch.Tensor) -> None:
    assert a.dtype == b.dtype and a.shape == b.shape
    assert torch.equal(a, b) or torch.allclose(a, b, rtol=0, atol=0, equal_nan=True)


def _parameter(kind: str, batch: int, low: float, high: float, seed: int):
    g = torch.Generator().manual_seed(seed)
    value = low + (high - low) * torch.rand(batch, generator=g)
    if kind == "number":
        return float(value[0])
    if kind == "0-d":
        return value[0].clone()
    return value


def _case(seed: int, batch: int, n: int, double: bool, kind: str):
    """Random rows and a rate (R or R_max) and alpha_s of the given kind."""
    obs = random_rows(seed, LAYOUT, batch, n, torch.float64 if double else torch.float32)
    return obs, _parameter(kind, batch, 0.0, 1.0, seed), _parameter(kind, batch, 0.5, 8.0, seed + 1)


_CASES = dict(seed=st.integers(0, 2**31 - 1), batch=st.integers(1, 4), n=st.integers(1, 12),
              double=st.booleans(), kind=st.sampled_from(["number", "0-d", "per-row"]))


@settings(max_examples=60, deadline=None)
@given(**_CASES, hide=st.booleans(), with_index=st.booleans())
def test_degradation_models_equal_torch(seed: int, batch: int, n: int, double: bool, kind: str,
                                        hide: bool, with_index: bool) -> None:
    obs, R, alpha = _case(seed, batch, n, double, kind)
    adversary = "hide_danger" if hide else "show_danger"
    index = None
    if with_index:
        pairs = read_pairs(LAYOUT, obs)
        index = SlotIndex(pairs.row, pairs.slot, pairs.group)
    common = dict(adversary=adversary, alpha_s=alpha)
    _same(adversarial_observation(LAYOUT, obs, R, kernel="torch", **common),
          adversarial_observation(LAYOUT, obs, R, kernel="fused", index=index, **common))
    key = torch.arange(batch, dtype=torch.int64) * 977 + seed
    step = torch.full((batch,), seed % 50, dtype=torch.int64)
    _same(contaminated_observation(LAYOUT, obs, R, key=key, step=step, kernel="torch", **common),
          contaminated_observation(LAYOUT, obs, R, key=key, step=step, kernel="fused", index=index,
                                   **common))
    active = (obs != 0).any(-1) if hide else None
    _same(uniform_observation(LAYOUT, obs, R, key=key, step=step, active=active, kernel="torch"),
          uniform_observation(LAYOUT, obs, R, key=key, step=step, active=active, kernel="fused",
                              index=index))


@settings(max_examples=60, deadline=None)
@given(**_CASES, gamma_kind=st.sampled_from(["number", "per-row"]), given_active=st.booleans())
def test_worst_case_and_cbf_equal_torch(seed: int, batch: int, n: int, double: bool, kind: str,
                                        gamma_kind: str, given_active: bool) -> None:
    obs, R_max, alpha = _case(seed, batch, n, double, kind)
    gamma = _parameter(gamma_kind, batch, 0.05, 0.95, seed + 2)
    _same(worst_case_observation(LAYOUT, obs, R_max, alpha_s=alpha, kernel="torch"),
          worst_case_observation(LAYOUT, obs, R_max, alpha_s=alpha, kernel="fused"))
    active = (obs != 0).any(-1) if given_active else None
    reference = cbf_assessment(LAYOUT, obs, R_max, alpha_s=alpha, gamma=gamma, active=active,
                               kernel="torch")
    fast = cbf_assessment(LAYOUT, obs, R_max, alpha_s=alpha, gamma=gamma, active=active,
                          kernel="fused")
    for a, b in zip(reference, fast, strict=True):
        _same(a, b)
    nominal = torch.randint(0, 3, obs.shape[:-1], generator=torch.Generator().manual_seed(seed))
    a, b = (cbf_filter(LAYOUT, obs, nominal, R_max, alpha_s=alpha, gamma=gamma, kernel=kernel)
            for kernel in ("torch", "fused"))
    for field in ("action", "overridden", "infeasible", "min_barrier", "slack", "active"):
        _same(getattr(a, field), getattr(b, field))


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), rows=st.integers(1, 60), with_nan=st.booleans(),
       fallback=st.sampled_from(["least_violating", "nominal"]))
def test_action_choice_equals_torch(seed: int, rows: int, with_nan: bool, fallback: str) -> None:
    g = torch.Generator().manual_seed(seed)
    values = torch.tensor([-50.0, -1.0, -0.0, 0.0, 2.0, 40.0, math.inf, -math.inf, math.nan])
    pick = torch.randint(0, len(values) if with_nan else len(values) - 1, (2, rows, 3), generator=g)
    slack = values[pick]
    nominal = torch.randint(0, 3, (2, rows), generator=g)
    active = torch.rand(2, rows, generator=g) < 0.8
    reference = select_action(slack, nominal, active, fallback, kernel="torch")
    fast = select_action(slack, nominal, active, fallback, kernel="fused")
    _same(reference[0], fast[0])
    _same(reference[1], fast[1])
    # The decision with its override mask (one pass, a shortcut for certified codes): the same.
    overridden = active & (reference[0] != nominal)
    for kernel in ("torch", "fused"):
        action, override, infeasible = decide_codes(slack, nominal, active, fallback, kernel=kernel)
        _same(reference[0], action)
        _same(overridden, override)
        _same(reference[1], infeasible)


def _tie_row(layout: ObservationLayout) -> torch.Tensor:
    """One observer flying north with two intruders mirrored across its track, same speed and
    heading: their true barriers tie exactly (``v_rel = 0``, equal ``|r|``), but the own
    block moves differently for each (``sign(r~ . d_i)`` differs), so the tie-break shows."""
    row = torch.zeros(layout.size)
    row[layout.own_index("speed")] = 20.0
    row[layout.own_index("heading")] = math.pi / 2
    row[layout.own_index("distance_to_goal")] = 3000.0
    for k, north in enumerate((-100.0, 100.0)):  # rel = p_j - p_i, so r = (50, +-100)
        for name, value in (("rel_east", -50.0), ("rel_north", north), ("speed", 20.0),
                            ("heading", math.pi / 2), ("valid", 1.0)):
            row[layout.intruder_column(k, name)] = value
    return row


def test_edge_values_equal_torch() -> None:
    """Zero relative components (sign conventions), an exact tie between intruders (the
    first slot wins) and NaN entries (segment minima propagate NaN, rows keep their own
    block)."""
    obs = random_rows(7, LAYOUT, 2, 6, torch.float32)
    obs[0, 0, LAYOUT.intruder_column(0, "rel_east")] = 0.0
    obs[0, 0, LAYOUT.intruder_column(0, "rel_north")] = 0.0
    obs[1, 2] = _tie_row(LAYOUT)
    with_nan = obs.clone()
    with_nan[0, 1, LAYOUT.intruder_column(1, "rel_east")] = math.nan
    with_nan[0, 1, LAYOUT.intruder_column(1, "valid")] = 1.0
    for case in (obs, with_nan):
        for adversary in ("hide_danger", "show_danger"):
            _same(adversarial_observation(LAYOUT, case, 0.4, adversary=adversary, kernel="torch"),
                  adversarial_observation(LAYOUT, case, 0.4, adversary=adversary, kernel="fused"))
        _same(worst_case_observation(LAYOUT, case, 0.4, kernel="torch"),
              worst_case_observation(LAYOUT, case, 0.4, kernel="fused"))
        for a, b in zip(cbf_assessment(LAYOUT, case, 0.4, kernel="torch"),
                        cbf_assessment(LAYOUT, case, 0.4, kernel="fused"), strict=True):
            _same(a, b)
    # The tie matters: the first slot's own speed differs from the second's.
    tie = _tie_row(LAYOUT).reshape(1, 1, -1)
    first = adversarial_observation(LAYOUT, tie, 0.5, kernel="fused")[0, 0, LAYOUT.own_index("speed")]
    assert first == 20.0 + 0.5 * 2.0  # slot 0 (r~_north > 0): pushed by +R kappa_v; slot 1: -


def test_in_place_writes_only_the_given_rows() -> None:
    obs = spare_copy(random_rows(3, LAYOUT, 2, 5, torch.float32))
    expected = adversarial_observation(LAYOUT, obs, 0.5, kernel="torch")
    out = adversarial_observation(LAYOUT, obs, 0.5, kernel="fused", in_place=True)
    assert out.data_ptr() == obs.data_ptr()
    _same(out, expected)
    original = random_rows(3, LAYOUT, 2, 5, torch.float32)
    copy = adversarial_observation(LAYOUT, original, 0.5, kernel="fused")
    assert torch.equal(original, random_rows(3, LAYOUT, 2, 5, torch.float32))  # input untouched
    _same(copy, expected)


def test_outputs_held_by_the_caller_are_never_reused() -> None:
    first = random_rows(11, LAYOUT, 4, 12, torch.float32)
    second = random_rows(12, LAYOUT, 4, 12, torch.float32)
    slack, least, _ = cbf_assessment(LAYOUT, first, 0.5, kernel="fused")
    kept = slack.clone(), least.clone()
    nominal = torch.ones(4, 12, dtype=torch.long)
    action, _ = select_action(slack, nominal, torch.ones(4, 12, dtype=torch.bool), kernel="fused")
    kept_action = action.clone()
    for _ in range(3):
        other = cbf_assessment(LAYOUT, second, 0.5, kernel="fused")
        select_action(other[0], nominal, torch.ones(4, 12, dtype=torch.bool), kernel="fused")
    assert torch.equal(slack, kept[0]) and torch.equal(least, kept[1])
    assert torch.equal(action, kept_action)


def test_kernel_choice_is_validated() -> None:
    obs = random_rows(1, LAYOUT, 1, 3, torch.float32)
    with pytest.raises(ValueError, match="kernel must be one of"):
        adversarial_observation(LAYOUT, obs, 0.5, kernel="numba")
    with pytest.raises(ValueError, match="kernel='fused' is not available"):
        worst_case_observation(LAYOUT, obs, 0.5, solver="exact", kernel="fused")
    grad = obs.clone().requires_grad_(True)
    with pytest.raises(ValueError, match="gradients"):
        adversarial_observation(LAYOUT, grad, 0.5, kernel="fused")
    # auto takes the torch path where the kernel does not apply, and gradients flow there.
    adversarial_observation(LAYOUT, grad, 0.5).sum().backward()
    assert grad.grad is not None
    for kernel in ("torch", "fused"):
        with pytest.raises(ValueError, match="active must have shape"):
            cbf_assessment(LAYOUT, obs, 0.5, active=torch.ones(2, dtype=torch.bool), kernel=kernel)
        with pytest.raises(ValueError, match="active must have shape"):
            uniform_observation(LAYOUT, obs, 0.5, key=torch.zeros(1, dtype=torch.long),
                                step=torch.zeros(1, dtype=torch.long), active=torch.ones(2, dtype=torch.bool),
                                kernel=kernel)
    with pytest.raises(ValueError, match="R of shape"):
        adversarial_observation(LAYOUT, random_rows(1, LAYOUT, 2, 3, torch.float32),
                                torch.tensor([0.1, 0.2, 0.3]), kernel="fused")


@pytest.mark.parametrize("kernel", ["torch", "fused"])
def test_random_models_check_the_stream_per_batch_row(kernel: str) -> None:
    obs = random_rows(2, LAYOUT, 3, 4, torch.float32)
    short = torch.zeros(2, dtype=torch.int64)
    for model in (contaminated_observation, uniform_observation):
        with pytest.raises(ValueError, match="one entry per batch row"):
            model(LAYOUT, obs, 0.5, key=short, step=short, kernel=kernel)


def test_without_numba_auto_falls_back_to_torch(monkeypatch: pytest.MonkeyPatch) -> None:
    obs = random_rows(5, LAYOUT, 2, 4, torch.float32)
    expected = adversarial_observation(LAYOUT, obs, 0.5)
    monkeypatch.setattr(pair_kernel, "AVAILABLE", False)
    assert not fused.use_fused("auto", obs)
    _same(adversarial_observation(LAYOUT, obs, 0.5), expected)
    with pytest.raises(ValueError, match="numba is not installed"):
        adversarial_observation(LAYOUT, obs, 0.5, kernel="fused")


def _episode(monkeypatch: pytest.MonkeyPatch | None, make) -> list[tuple[np.ndarray, ...]]:
    if monkeypatch is not None:  # every stage call takes the torch path
        for module in ("degradation", "worst_case", "cbf"):
            monkeypatch.setattr(f"uas_sep_env.filters.{module}.use_fused", lambda *a, **k: False)
    env = make(gym.make("UASSep-v0"))
    obs, info = env.reset(seed=5)
    rng = np.random.default_rng(2)
    out = []
    n = env.unwrapped.n_flights
    for _ in range(300):
        obs, reward, terminated, truncated, info = env.step(rng.integers(0, 3, n))
        filtered = info["cbf"]["filtered_action"] if "cbf" in info else np.zeros(1)
        out.append((obs["observation"].copy(), np.asarray(reward).copy(), np.asarray(filtered).copy(),
                    info["positions_m"].copy()))
        if terminated or truncated:
            break
    env.close()
    return out


@pytest.mark.parametrize("make", [
    lambda e: GNSSDegradation(e, R=0.6),
    lambda e: GNSSDegradation(e, R=0.6, model="contamination"),
    lambda e: GNSSDegradation(e, R=0.6, model="uniform"),
    lambda e: ObservationFilter(CBFActionFilter(GNSSDegradation(e, R=0.5), R_max=0.5), R_max=0.5),
], ids=["adversarial", "contamination", "uniform", "stack"])
def test_wrapper_episodes_equal_under_both_kernels(monkeypatch: pytest.MonkeyPatch, make) -> None:
    fast = _episode(None, make)
    reference = _episode(monkeypatch, make)
    assert len(fast) == len(reference)
    for a, b in zip(fast, reference, strict=True):
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("path", ["kernel", "torch"])
def test_row_checks_agree_on_both_paths(monkeypatch: pytest.MonkeyPatch, path: str) -> None:
    """check_finite_rows: the one-pass kernel predicate and the torch checks accept and reject
    the same rows (finite entries whose sum overflows are accepted by both)."""
    from uas_sep_env.filters.pairs import check_finite_rows

    if path == "torch":
        monkeypatch.setattr(pair_kernel, "AVAILABLE", False)
    clean = random_rows(9, LAYOUT, 2, 5, torch.float32)
    assert check_finite_rows(LAYOUT, clean) is clean
    huge = clean.clone()
    huge[0, 0, LAYOUT.own_index("distance_to_goal")] = 3e38
    huge[0, 1, LAYOUT.own_index("distance_to_goal")] = 3e38
    check_finite_rows(LAYOUT, huge)  # finite: the float32 sum overflows, the entries do not
    for value in (math.nan, math.inf, -math.inf):
        bad = clean.clone()
        bad[1, 3, LAYOUT.intruder_column(2, "speed")] = value
        with pytest.raises(ValueError, match=r"entry \(1, 3, "):
            check_finite_rows(LAYOUT, bad)
    flagged = clean.clone()
    flagged[0, 4, LAYOUT.intruder_column(1, "valid")] = 0.5
    with pytest.raises(ValueError, match="validity flags"):
        check_finite_rows(LAYOUT, flagged)


@given(keys=st.lists(st.integers(-2**63, 2**63 - 1), min_size=1, max_size=20),
       salt=st.integers(0, 2**32 - 1), step=st.integers(0, 86_400))
@settings(max_examples=60, deadline=None)
def test_stream_bases_hash_as_rng_combine(keys: list[int], salt: int, step: int) -> None:
    """The compiled stream bases (the sensing pass's contamination draws) equal
    ``combine(combine(key, salt), step)`` bit for bit."""
    key = torch.tensor(keys, dtype=torch.long)
    steps = torch.arange(len(keys), dtype=torch.long) + step
    assert np.array_equal(pair_kernel.stream_bases(key.numpy(), salt, steps.numpy()),
                          combine(combine(key, salt), steps).numpy())
    assert np.array_equal(pair_kernel.stream_bases(key.numpy(), None, steps.numpy()),
                          combine(key, steps).numpy())
