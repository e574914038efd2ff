"""Remote ID sensing against a brute-force reference: which intruders fill each slot, the
nearest separations and the observation rows built only from the slots that hold an aircraft,
for both implementations of :func:`uas_sep_env.simulator.sensing.sense` (torch operators and the fused
CPU kernel)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from uas_sep_env.layout import ObservationLayout
from uas_sep_env.simulator import sensing_kernel
from uas_sep_env.simulator.sensing import in_range_pairs, kept_pairs, sense, traffic_picture

KERNELS = ["torch", pytest.param("fused", marks=pytest.mark.skipif(not sensing_kernel.AVAILABLE,
                                                                    reason="numba not installed"))]

RANGE_M = 750.0
K = 3


@st.composite
def airspaces(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions on a 1 m grid within +-1000 m (squared separations exact in float32, so
    the reference ranks exactly as the simulator), an active mask and own-block values."""
    b = draw(st.integers(1, 3))
    n = draw(st.integers(1, 9))
    position = np.array(draw(st.lists(st.integers(-1000, 1000), min_size=b * n * 2, max_size=b * n * 2)),
                        dtype=np.float32).reshape(b, n, 2)
    active = np.array(draw(st.lists(st.booleans(), min_size=b * n, max_size=b * n))).reshape(b, n)
    own = np.array(draw(st.lists(st.floats(-30, 30, width=32), min_size=b * n * 4, max_size=b * n * 4)),
                   dtype=np.float32).reshape(b, n, 4)
    return position, active, own


def _reference(position: np.ndarray, active: np.ndarray, own: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per aircraft: the K nearest active others strictly within range (ties by slot)."""
    b, n, _ = position.shape
    ids = np.full((b, n, K), -1)
    nearest = np.full((b, n), np.inf, dtype=np.float32)
    kinematics = np.concatenate([position, own[..., :2]], axis=-1)
    rows = np.zeros((b, n, 4 + 5 * K), dtype=np.float32)
    for row in range(b):
        for i in range(n):
            if not active[row, i]:
                continue
            rows[row, i, :4] = own[row, i]
            others = []
            for j in range(n):
                if j != i and active[row, j]:
                    rel = position[row, j] - position[row, i]
                    sq = float(rel[0]) ** 2 + float(rel[1]) ** 2
                    if sq < RANGE_M**2:
                        others.append((sq, j))
            for rank, (sq, j) in enumerate(sorted(others)[:K]):
                ids[row, i, rank] = j
                if rank == 0:
                    # torch's float32 sqrt (not always correctly rounded), as the simulator's
                    nearest[row, i] = float(torch.tensor([sq], dtype=torch.float32).sqrt())
                rel = kinematics[row, j, :2] - kinematics[row, i, :2]
                rows[row, i, 4 + 5 * rank:9 + 5 * rank] = [*rel, *kinematics[row, j, 2:], 1.0]
    return ids, nearest, rows


@pytest.mark.parametrize("kernel", KERNELS)
@settings(max_examples=60, deadline=None)
@given(case=airspaces())
def test_slots_distances_and_rows_match_brute_force(kernel: str,
                                                    case: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    position, active, own = case
    b, n, _ = position.shape
    layout = ObservationLayout(num_intruders=K, sensing_range_m=RANGE_M, max_distance_to_goal_m=1e4)
    pos_t, active_t, own_t = torch.from_numpy(position), torch.from_numpy(active), torch.from_numpy(own)
    sensed = sense(layout, pos_t, active_t, tuple(own_t.unbind(-1)), kernel)
    ids, nearest, rows = sensed.intruder_ids, sensed.nearest_m, sensed.observation

    ref_ids, ref_nearest, ref_rows = _reference(position, active, own)
    np.testing.assert_array_equal(ids.numpy(), ref_ids)
    np.testing.assert_array_equal(nearest.numpy(), ref_nearest)
    np.testing.assert_array_equal(rows.numpy(), ref_rows)
    # Empty intruder slots are +0.0 bit for bit (no -0.0 from masking), whatever the geometry.
    empty = (ids < 0).unsqueeze(-1).expand(b, n, K, 5)
    slot_bits = rows[..., 4:].reshape(b, n, K, 5).view(torch.int32)
    assert bool((slot_bits[empty] == 0).all())
    # The kept slots list exactly the filled intruder slots, in (row, owner, rank) order.
    filled = torch.nonzero(ids >= 0)
    assert torch.equal(torch.stack([sensed.kept_row, sensed.kept_own_slot, sensed.kept_rank], -1), filled)


@pytest.mark.skipif(not sensing_kernel.AVAILABLE, reason="numba not installed")
@settings(max_examples=40, deadline=None)
@given(case=airspaces())
def test_the_fused_pass_writes_every_element_of_its_outputs(case: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    """The pass takes its output storage unfilled (recycled buffers hold an earlier step's
    rows): storage full of NaN and stale ids gives the brute-force rows and ids all the same."""
    position, active, own = case
    b, n, _ = position.shape
    observation = np.full((b, n, 4 + 5 * K), np.nan, np.float32)
    ids = np.full((b, n, K), 7, np.int64)
    sensing_kernel.sense_rows(position, active, *(np.ascontiguousarray(own[..., c]) for c in range(4)),
                              RANGE_M, K, observation, ids)
    ref_ids, _, ref_rows = _reference(position, active, own)
    np.testing.assert_array_equal(ids, ref_ids)
    np.testing.assert_array_equal(observation, ref_rows)
    assert not np.signbit(observation[..., 4:][ref_ids.repeat(5, axis=-1) < 0]).any()  # empty slots +0.0


def test_kept_pairs_are_each_owners_nearest_in_order() -> None:
    # Four aircraft on a line 100 m apart: aircraft 0 sees 1, 2, 3 at 100, 200, 300 m.
    position = torch.tensor([[[0.0, 0.0], [100.0, 0.0], [200.0, 0.0], [300.0, 0.0]]])
    active = torch.ones(1, 4, dtype=torch.bool)
    kept = kept_pairs(in_range_pairs(traffic_picture(position, active), RANGE_M), 2)
    owner0 = kept.own_slot == 0
    assert kept.intruder_slot[owner0].tolist() == [1, 2]
    assert kept.rank[owner0].tolist() == [0, 1]
    assert int(kept.rank.max()) == 1 and kept.row.numel() == 8
