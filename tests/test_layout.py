"""The observation layout is the one source of truth, and the table of docs/environment.md matches it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from uas_sep_env.layout import ObservationLayout


def test_sizes_and_indices() -> None:
    layout = ObservationLayout(num_intruders=8)
    assert layout.size == 4 + 8 * 5
    assert layout.own_index("distance_to_goal") == 2
    assert layout.intruder_column(0, "rel_east") == 4
    assert layout.intruder_column(7, "valid") == 4 + 7 * 5 + 4
    with pytest.raises(KeyError):
        layout.own_index("altitude")
    with pytest.raises(IndexError):
        layout.intruder_column(8, "valid")


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_split_join_round_trip(backend) -> None:  # type: ignore[no-untyped-def]
    layout = ObservationLayout(num_intruders=3)
    rows = np.arange(2 * 5 * layout.size, dtype=np.float32).reshape(2, 5, layout.size)
    if backend == "torch":
        rows = torch.from_numpy(rows)
    own, intruders = layout.split(rows)
    assert tuple(own.shape) == (2, 5, 4) and tuple(intruders.shape) == (2, 5, 3, 5)
    assert (layout.join(own, intruders) == rows).all()
    with pytest.raises(ValueError, match="last dimension"):
        layout.split(rows[..., :-1])


def test_margins_widen_bounds() -> None:
    layout = ObservationLayout(sensing_range_m=750.0)
    wide = layout.with_margins(120.0, 2.0)
    low, high = layout.bounds()
    wlow, whigh = wide.bounds()
    assert (wlow <= low).all() and (whigh >= high).all()
    assert whigh[layout.intruder_column(0, "rel_east")] == 870.0


@pytest.mark.parametrize("kwargs", [{"num_intruders": 0}, {"sensing_range_m": -1.0},
                                    {"max_distance_to_goal_m": float("nan")}, {"speed_margin_mps": -1.0}])
def test_bad_layout_parameters(kwargs) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError):
        ObservationLayout(**kwargs)


def test_environment_doc_observation_table_matches_layout() -> None:
    doc = (Path(__file__).resolve().parents[1] / "docs" / "environment.md").read_text()
    assert ObservationLayout().markdown_table() in doc
