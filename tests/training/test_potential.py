"""The conflict potential and its shaping: the closed form on known encounters, the
telescoping that makes it potential-based, and the learner using it only for advantages."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torchrl.collectors import Collector
from uas_sep_env.baselines.ppo import make_networks

from uas_sep_env.keys import ACTIVE_KEY, REWARD_KEY
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.scenario import default_scenario
from uas_sep_env.training import TrainConfig
from uas_sep_env.training.learner import ADVANTAGE, advantages, make_models
from uas_sep_env.training.potential import ConflictPotential, shaped_reward
from uas_sep_env.training.ppo import make_env

LAYOUT = ObservationLayout()


def _row(own_speed: float, own_heading: float, *intruders: tuple[float, float, float, float]) -> torch.Tensor:
    """One observation row: own speed/heading, then ``(rel_east, rel_north, speed, heading)``
    intruders in the first slots (valid), the other slots empty."""
    row = torch.zeros(LAYOUT.size, dtype=torch.float64)
    row[LAYOUT.own_index("speed")] = own_speed
    row[LAYOUT.own_index("heading")] = own_heading
    for slot, (east, north, speed, heading) in enumerate(intruders):
        for name, value in (("rel_east", east), ("rel_north", north), ("speed", speed),
                            ("heading", heading), ("valid", 1.0)):
            row[LAYOUT.intruder_column(slot, name)] = value
    return row


def test_head_on_conflict_has_the_closed_form_value() -> None:
    # Head-on at 20 m/s each, 800 m apart: closest approach 0 m after 20 s.
    phi = ConflictPotential(10.0, radius_m=200.0, horizon_s=60.0)
    value = phi(_row(20.0, 0.0, (800.0, 0.0, 20.0, math.pi)), LAYOUT)
    assert float(value) == pytest.approx(-10.0 * (1 - 0.0 / 200) * (1 - 20.0 / 60.0), rel=1e-9)
    # An offset of 50 m at the closest approach: severity 1 - 50/200.
    value = phi(_row(20.0, 0.0, (800.0, 50.0, 20.0, math.pi)), LAYOUT)
    assert float(value) == pytest.approx(-10.0 * 0.75 * (1 - 20.0 / 60.0), rel=1e-9)


def test_wide_passes_diverging_pairs_and_empty_slots_cost_nothing() -> None:
    phi = ConflictPotential(10.0)
    assert float(phi(_row(20.0, 0.0), LAYOUT)) == 0.0  # no intruder
    assert float(phi(_row(20.0, 0.0, (800.0, 300.0, 20.0, math.pi)), LAYOUT)) == 0.0  # passes 300 m wide
    assert float(phi(_row(20.0, 0.0, (-300.0, 0.0, 20.0, math.pi)), LAYOUT)) == 0.0  # moving apart
    assert float(phi(_row(20.0, 0.0, (3000.0, 0.0, 20.0, math.pi)), LAYOUT)) == 0.0  # beyond the horizon


def test_potential_sums_over_intruders_and_batches() -> None:
    phi = ConflictPotential(2.0)
    a, b = (800.0, 0.0, 20.0, math.pi), (0.0, 150.0, 20.0, 0.0)  # a head-on, a parallel neighbour
    rows = torch.stack([_row(20.0, 0.0, a), _row(20.0, 0.0, b), _row(20.0, 0.0, a, b)])
    values = phi(rows, LAYOUT)
    assert values.shape == (3,)
    assert float(values[2]) == pytest.approx(float(values[0] + values[1]), rel=1e-12)
    assert float(values[1]) == pytest.approx(-2.0 * (1 - 150 / 200), rel=1e-9)  # t* = 0


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-20.0, 0.0), min_size=2, max_size=30), st.floats(0.5, 1.0),
       st.lists(st.floats(-5.0, 5.0), min_size=30, max_size=30))
def test_shaping_telescopes_to_minus_the_first_potential(potentials: list[float], gamma: float,
                                                          rewards: list[float]) -> None:
    # One flight of T steps, terminated at its last: the discounted shaped return is the
    # discounted env return minus Phi(o_0) (potential-based shaping).
    t = len(potentials) - 1
    phi = torch.tensor(potentials, dtype=torch.float64)
    reward = torch.tensor(rewards[:t], dtype=torch.float64).unsqueeze(-1)
    terminated = torch.zeros(t, 1, dtype=torch.bool)
    terminated[-1] = True
    active = torch.ones(t, 1, dtype=torch.bool)
    shaped = shaped_reward(reward, phi[:-1], phi[1:], terminated, active, gamma).squeeze(-1)
    discount = gamma ** torch.arange(t, dtype=torch.float64)
    assert float((discount * shaped).sum()) == pytest.approx(
        float((discount * reward.squeeze(-1)).sum()) - potentials[0], abs=1e-9)


def test_inactive_aircraft_are_not_shaped() -> None:
    reward = torch.tensor([[0.5], [0.0]])
    out = shaped_reward(reward, torch.tensor([-3.0, -3.0]), torch.tensor([-1.0, -1.0]),
                        torch.zeros(2, 1, dtype=torch.bool), torch.tensor([[True], [False]]), 0.9)
    assert out.tolist() == [[pytest.approx(0.5 + 0.9 * -1.0 + 3.0)], [0.0]]


@pytest.mark.parametrize(("field", "value"), [("conflict_shaping_weight", -1.0),
                                              ("conflict_shaping_radius_m", 0.0),
                                              ("conflict_shaping_horizon_s", float("nan"))])
def test_bad_shaping_parameters_are_refused_by_name(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        TrainConfig(**{field: value})


def test_learner_shapes_the_advantages_but_records_the_env_reward() -> None:
    base = TrainConfig(num_envs=2, rollout_steps=120, embed_dim=16, num_heads=2, progress=False)
    shaped_config = TrainConfig(**{**base.__dict__, "conflict_shaping_weight": 10.0})
    torch.manual_seed(0)
    env, _ = make_env(base, default_scenario())
    actor_net, critic_net = make_networks(env.base_env.layout, 16, 2)
    plain, shaped = make_models(base, actor_net, critic_net), make_models(shaped_config, actor_net, critic_net)
    assert plain.shaping is None and shaped.shaping is not None
    collector = Collector(env, plain.actor, frames_per_batch=240, total_frames=240)
    data = next(iter(collector))
    collector.shutdown()
    reward = data.get(("next", *REWARD_KEY)).clone()
    other = data.clone()
    advantages(plain, data)
    advantages(shaped, other)
    torch.testing.assert_close(other.get(("next", *REWARD_KEY)), reward, rtol=0, atol=0)
    active = data.get(ACTIVE_KEY)
    differs = (data.get(ADVANTAGE) != other.get(ADVANTAGE))[active]
    assert bool(differs.any())  # encounters in 240 frames of the default scenario shape them
