"""The gathered-pairs hand-off between stages (:mod:`uas_sep_env.stages._chain`): a chain of
stages gives the same results with and without it, takes it only along an unbroken chain of
stage adapters, and never outside one."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from torchrl.envs import Compose, Transform, TransformedEnv

import uas_sep_env  # noqa: F401  (registers UASSep-v0)
from uas_sep_env import UASSepTorchEnv
from uas_sep_env.filters import handoff, pair_kernel
from uas_sep_env.filters.degradation import adversarial_observation
from uas_sep_env.filters.worst_case import worst_case_observation
from uas_sep_env.keys import ACTION_KEY, OBSERVATION_KEY, report_key
from uas_sep_env.stages import StageTransform, make_filter, make_threat
from uas_sep_env.stages.stack import StageStack
from uas_sep_env.stages.threats.adversarial import AdversarialDegradation

pytestmark = pytest.mark.skipif(not pair_kernel.AVAILABLE, reason="the hand-off is between fused kernels")

STACK = StageStack(threat="adversarial", R=0.6, filter="observation+action", R_max=0.6)


@pytest.fixture(autouse=True)
def _post_hoc_threat(monkeypatch: pytest.MonkeyPatch) -> None:
    """The hand-off is between post-hoc stages: the threat here runs as one (not inside the
    sensing pass, :mod:`uas_sep_env.stages._in_sensing`, tested in test_in_sensing.py)."""
    from uas_sep_env.stages import _in_sensing

    monkeypatch.setattr(_in_sensing, "threat_of", lambda stage, airspace: None)


def _without_handoff(monkeypatch: pytest.MonkeyPatch) -> None:
    from uas_sep_env.stages import _chain

    monkeypatch.setattr(_chain, "accept_offers", lambda *args: None)
    handoff.accept_offers(False)


class _ShiftInPlace(Transform):
    """A foreign transform that moves every intruder east 7 m in place, through NumPy (torch
    would not notice the write)."""

    def __init__(self) -> None:
        super().__init__(in_keys=[OBSERVATION_KEY], out_keys=[OBSERVATION_KEY])

    def _call(self, next_tensordict):  # type: ignore[no-untyped-def]
        rows = next_tensordict.get(OBSERVATION_KEY).numpy()
        rows[..., 4::5] += 7.0 * rows[..., 8::5]  # rel_east of valid slots
        return next_tensordict

    def _reset(self, tensordict, tensordict_reset):  # type: ignore[no-untyped-def]
        return self._call(tensordict_reset)


def _transforms(foreign: bool) -> Compose:
    threat, action, observation = (StageTransform(s) for s in STACK.stages())
    parts = [threat, _ShiftInPlace(), action, observation] if foreign else [threat, action, observation]
    return Compose(*parts)


def _rollout(foreign: bool = False, steps: int = 40,
             gathers: list[int] | None = None) -> list[dict[str, torch.Tensor]]:
    """``steps`` random steps; ``gathers`` is emptied after the reset (it counts the steps'
    gathers)."""
    env = TransformedEnv(UASSepTorchEnv(num_envs=3, seed=5), _transforms(foreign))
    g = torch.Generator().manual_seed(1)
    td = env.reset()
    if gathers is not None:
        gathers.clear()
    shape = env.full_action_spec[ACTION_KEY].shape
    out = []
    with torch.inference_mode():
        for _ in range(steps):
            td[ACTION_KEY] = torch.randint(0, 3, shape, generator=g)
            td = env.step(td)
            out.append({"observation": td["next", OBSERVATION_KEY].clone(),
                        "slack": td[("next", *report_key("cbf", "slack"))].clone(),
                        "filtered": td[("next", *report_key("cbf", "filtered_action"))].clone()})
            td = td["next"]
    return out


def _assert_same(a: list[dict[str, torch.Tensor]], b: list[dict[str, torch.Tensor]]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        for key in x:
            assert torch.equal(x[key], y[key]), key


def test_torchrl_chain_equals_the_chain_without_handoff(monkeypatch: pytest.MonkeyPatch,
                                                        gathers: list[int]) -> None:
    with_handoff = _rollout(gathers=gathers)
    # The threat gathers; the action and observation filters take its pairs.
    assert len(gathers) == 40
    _without_handoff(monkeypatch)
    without = _rollout(gathers=gathers)
    assert len(gathers) == 3 * 40
    _assert_same(with_handoff, without)


def test_a_foreign_transform_in_between_breaks_the_chain(monkeypatch: pytest.MonkeyPatch,
                                                         gathers: list[int]) -> None:
    chained = _rollout(foreign=True, gathers=gathers)
    # The threat gathers; behind the foreign transform the filters read the intruders from
    # its rows (no simulator slot index, so no hand-off): each gathers its own.
    assert len(gathers) == 3 * 40
    _without_handoff(monkeypatch)
    _assert_same(chained, _rollout(foreign=True))
    assert not torch.equal(chained[-1]["observation"], _rollout()[-1]["observation"])  # it did shift


def test_partial_resets_equal_the_chain_without_handoff(monkeypatch: pytest.MonkeyPatch) -> None:
    def run() -> list[torch.Tensor]:
        env = TransformedEnv(UASSepTorchEnv(num_envs=3, seed=2), _transforms(foreign=False))
        hold = torch.ones(env.full_action_spec[ACTION_KEY].shape, dtype=torch.long)
        td, out = env.reset(), []
        with torch.inference_mode():
            for t in range(50):
                td = env.step(td.set(ACTION_KEY, hold))["next"]
                if t in (20, 35):  # restart rows 0 and 2 (then row 1) mid-run
                    mask = torch.tensor([[True], [False], [True]] if t == 20 else [[False], [True], [False]])
                    td = env.reset(td.set("_reset", mask))
                out.append(td[OBSERVATION_KEY].clone())
                out.append(td[report_key("cbf", "slack")].clone())
        return out

    chained = run()
    _without_handoff(monkeypatch)
    for a, b in zip(chained, run(), strict=True):
        assert torch.equal(a, b)


class _NoisyAdversarial(AdversarialDegradation):
    """A subclass that changes the kernel's output after it ran (in place, via NumPy): it
    does not declare ``offers_pairs``, so its output's pairs must not pass on."""

    name = "noisy_adversarial_test"

    def transform(self, ctx):  # type: ignore[no-untyped-def]
        out = super().transform(ctx)
        out.numpy()[..., 4::5] += 3.0 * out.numpy()[..., 8::5]
        return out


def test_a_subclass_does_not_inherit_the_offer(monkeypatch: pytest.MonkeyPatch, gathers: list[int]) -> None:
    def run() -> torch.Tensor:
        torch.manual_seed(0)  # the rollout's random actions
        env = TransformedEnv(UASSepTorchEnv(num_envs=2, seed=3), Compose(
            StageTransform(_NoisyAdversarial(R=0.5)), StageTransform(make_filter("observation", 0.5))))
        td = env.rollout(30, break_when_any_done=False)
        return td["next", OBSERVATION_KEY]

    chained = run()
    assert len(gathers) == 2 * 31  # both gather, at the reset and every step
    gathers.clear()
    _without_handoff(monkeypatch)
    assert torch.equal(chained, run())


@pytest.mark.parametrize("vector", [False, True])
def test_gymnasium_chains_equal_the_chains_without_handoff(monkeypatch: pytest.MonkeyPatch,
                                                           gathers: list[int], vector: bool) -> None:
    """The wrappers work on copies of the rows they receive; the observation filter still
    takes the threat's pairs (the CBF filter decides at action time, outside the chain)."""
    def run() -> list[np.ndarray]:
        if vector:
            env = STACK.wrap(gym.make_vec("UASSep-v0", num_envs=3, vectorization_mode="vector_entry_point"))
        else:
            env = STACK.wrap(gym.make("UASSep-v0"))
        obs, _ = env.reset(seed=11)
        gathers.clear()
        rng = np.random.default_rng(0)
        out = [obs["observation"].copy()]
        for _ in range(40):
            obs, *_ = env.step(rng.integers(0, 3, size=env.action_space.shape))
            out.append(obs["observation"].copy())
        return out

    chained = run()
    assert len(gathers) == 2 * 40
    _without_handoff(monkeypatch)
    for a, b in zip(chained, run(), strict=True):
        np.testing.assert_array_equal(a, b)
    assert len(gathers) == 3 * 40


def test_standalone_calls_never_take_an_offer(gathers: list[int]) -> None:
    env = UASSepTorchEnv(num_envs=2, seed=0)
    td = env.reset()
    hold = torch.ones(env.full_action_spec[ACTION_KEY].shape, dtype=torch.long)
    for _ in range(200):
        td = env.step(td.set(ACTION_KEY, hold))["next"]
    layout, index = env.layout, env.airspace.slot_index()
    rows = td[OBSERVATION_KEY].clone()
    assert len(index.row) > 0
    from uas_sep_env.stages import _chain

    with _chain.link(make_threat("adversarial", 0.5), adjacent=False):
        degraded = adversarial_observation(layout, rows, 0.5, index=index)
    offer = handoff._STATE.offer
    assert offer is not None and offer.rows.data_ptr() == degraded.data_ptr()
    # Outside a link the offer stands but is not taken: a change the kernels cannot see
    # is read.
    degraded.numpy()[..., 4::5] += 5.0 * degraded.numpy()[..., 8::5]
    gathers.clear()
    fresh = worst_case_observation(layout, degraded, 0.5, index=index)
    assert len(gathers) == 1
    assert torch.equal(fresh, worst_case_observation(layout, degraded, 0.5, kernel="torch"))
