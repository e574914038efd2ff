"""The plan kernels give, bit for bit, the outputs the release before their speed-ups gave
(commit 609afcf, recorded in ``data/plan_kernel_cases.npz`` by ``plan_kernel_cases.py``) on
random pairs built to reach their edge cases and on the pairs of recorded rollouts, at
horizons from 1 to 120 s: the speed-ups skip only work that provably cannot change a result."""

from __future__ import annotations

import numpy as np
import pytest
from plan_kernel_cases import HORIZONS, RANDOM_CASES, load, run

CASES, RECORDED = load()


@pytest.mark.parametrize("horizon", HORIZONS)
@pytest.mark.parametrize("case", range(len(CASES)))
def test_outputs_equal_the_recorded_ones_bit_for_bit(case: int, horizon: int) -> None:
    pairs, errors = CASES[case]
    for name, values in zip(("best", "hold_action", "certified", "backup"), run(pairs, errors, horizon),
                            strict=True):
        expected = RECORDED[f"{case}/{horizon}/{name}"]
        assert values.dtype == expected.dtype and np.array_equal(values, expected), (name, case, horizon)


def test_the_cases_reach_pairs_that_walk_and_rows_with_several_pairs() -> None:
    """The cases are not trivial: each has rows with several pairs and certified codes, and
    the random and the recorded cases both have uncertified codes, for both filters."""
    negative = {"best": set(), "certified": set()}
    for case, (pairs, _) in enumerate(CASES):
        assert np.any(np.diff(pairs.row) == 0)
        for name in negative:
            slack = RECORDED[f"{case}/30/{name}"]
            assert np.any((slack > 0) & np.isfinite(slack))
            if np.any(slack < 0):
                negative[name].add(case < RANDOM_CASES)
    assert negative == {"best": {True, False}, "certified": {True, False}}


def test_the_cases_reach_every_outcome_of_the_predictive_screen() -> None:
    """The bit-for-bit check above covers the screen of the best-backup slack
    (``plan_kernel.screen_lanes``): in the random and the recorded cases alike, some lanes are
    settled by their first sample, some dropped by their row's threshold and some walked."""
    from uas_sep_env.filters import plan_kernel
    from uas_sep_env.filters.predictive import speed_law

    for case, (pairs, _) in enumerate(CASES):
        worst = np.full((int(pairs.row.max()) + 2, 3), np.inf)
        screen = plan_kernel.screen_lanes(pairs, speed_law(30), 200.0, worst)
        settled = int(np.isfinite(worst).sum())
        assert screen.w > 0 and screen.dropped > 0 and settled > 0, case
        assert screen.w + screen.dropped + settled <= 3 * int(pairs.constrain.sum()), case
