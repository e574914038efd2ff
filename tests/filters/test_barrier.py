"""Hand-worked barrier values h = |r|^2 - D^2 + alpha r.v_rel (alpha = 5 s, D = 100 m)."""

from __future__ import annotations

import math

import pytest
import torch
from filter_cases import CROSSING, HEAD_ON, IN_TRAIL, LAYOUT2, MERGING, rows

from uas_sep_env.filters.barrier import barrier, heading_vector, observation_barrier, relative_velocity

# r = p_i - p_j = -(rel); v_rel = v_i d_i - v_j d_j.
HAND_WORKED = [
    # head-on: r = (-400, 0), v_rel = 20(1,0) - 20(-1,0) = (40, 0), r.v = -16000
    # h = 160000 - 10000 + 5 * (-16000) = 70000
    (HEAD_ON, 70_000.0),
    # crossing: r = (-300, 300), v_rel = (20, 0) - (0, 20) = (20, -20), r.v = -12000
    # h = 180000 - 10000 - 60000 = 110000
    (CROSSING, 110_000.0),
    # in-trail (overtaking): r = (-200, 0), v_rel = (30 - 20, 0), r.v = -2000
    # h = 40000 - 10000 - 10000 = 20000
    (IN_TRAIL, 20_000.0),
    # merging: r = (-150, -150), d_j = (1, -1)/sqrt2, v_rel = (20 - 10 sqrt2, 10 sqrt2),
    # r.v = -150 (20 - 10 sqrt2) - 150 (10 sqrt2) = -3000; h = 45000 - 10000 - 15000 = 20000
    (MERGING, 20_000.0),
]


@pytest.mark.parametrize(("geometry", "expected"), HAND_WORKED,
                         ids=["head_on", "crossing", "in_trail", "merging"])
def test_observation_barrier_hand_worked(geometry, expected: float) -> None:
    h = observation_barrier(LAYOUT2, rows(LAYOUT2, [geometry]), 5.0)
    assert h[0, 0].item() == pytest.approx(expected, rel=1e-12, abs=1e-8)
    assert h[0, 1].item() == math.inf  # empty slot


def test_barrier_pieces() -> None:
    f64 = torch.float64
    d = heading_vector(torch.tensor([0.0, math.pi / 2], dtype=f64))
    assert torch.allclose(d, torch.tensor([[1.0, 0.0], [0.0, 1.0]], dtype=f64), atol=1e-15)
    v = relative_velocity(torch.tensor([20.0], dtype=f64), torch.tensor([0.0], dtype=f64),
                          torch.tensor([[20.0]], dtype=f64),
                          torch.tensor([[math.pi / 2]], dtype=f64))
    assert torch.allclose(v, torch.tensor([[[20.0, -20.0]]], dtype=f64))
    # Diverging pair: r = (200, 0), v_rel = (10, 0): h = 40000 - 10000 + 5 * 2000 = 40000.
    h = barrier(torch.tensor([200.0, 0.0]), torch.tensor([10.0, 0.0]), 5.0)
    assert h.item() == pytest.approx(40_000.0)


def test_per_row_alpha_broadcasts() -> None:
    batch = torch.stack([rows(LAYOUT2, [IN_TRAIL]), rows(LAYOUT2, [IN_TRAIL])])
    h = observation_barrier(LAYOUT2, batch, torch.tensor([5.0, 10.0]))
    # alpha = 10: 40000 - 10000 + 10 * (-2000) = 10000.
    assert h[:, 0, 0].tolist() == pytest.approx([20_000.0, 10_000.0])
    with pytest.raises(ValueError, match="alpha_s"):
        observation_barrier(LAYOUT2, batch, torch.tensor([5.0, 10.0, 1.0]))
