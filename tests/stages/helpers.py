"""Helpers shared by the stage tests."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs import Transform

from uas_sep_env.keys import OBSERVATION_KEY
from uas_sep_env.stages import _in_sensing as in_sensing

__all__ = ["ShiftIntruders", "random_traffic"]


def random_traffic(dtype: torch.dtype, seed: int, slowest_mps: float = 7.5
                   ) -> tuple[torch.Tensor, torch.Tensor, tuple[torch.Tensor, ...]]:
    """``(position (5, 24, 2), active (5, 24), own block)`` of random traffic for the sensing
    kernel: row 1 has aircraft sharing an east coordinate, row 2 a north one (signs of zero
    matter), row 3 none flying."""
    g = torch.Generator().manual_seed(seed)
    b, n = 5, 24
    position = (torch.rand(b, n, 2, generator=g, dtype=torch.float64) * 4000.0).round().to(dtype)
    position[1, :6, 0] = position[1, 0, 0]
    position[2, :6, 1] = position[2, 0, 1]
    active = torch.rand(b, n, generator=g) < 0.8
    active[3] = False
    own = tuple(x.to(dtype) for x in (torch.rand(b, n, generator=g) * 30.0 + slowest_mps,
                                      (torch.rand(b, n, generator=g) * 2.0 - 1.0) * torch.pi,
                                      torch.rand(b, n, generator=g) * 9000.0,
                                      torch.randint(-1, 2, (b, n), generator=g) * 2.57))
    return position, active, own


class ShiftIntruders(Transform):
    """A foreign transform that moves every valid intruder 7 m east (so a stage behind it
    must see its rows, never the simulator's)."""

    def __init__(self) -> None:
        super().__init__(in_keys=[OBSERVATION_KEY], out_keys=[OBSERVATION_KEY])

    def _call(self, next_tensordict):  # type: ignore[no-untyped-def]
        rows = next_tensordict.get(OBSERVATION_KEY).clone()
        rows[..., 4::5] += 7.0 * rows[..., 8::5]
        next_tensordict.set(OBSERVATION_KEY, rows)
        return next_tensordict

    def _reset(self, tensordict, tensordict_reset):  # type: ignore[no-untyped-def]
        return self._call(tensordict_reset)


def all_post_hoc(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every stage post hoc: no adapter finds a sensing form (threat or filter)."""
    monkeypatch.setattr(in_sensing, "threat_of", lambda stage, airspace, *args, **kwargs: None)
    monkeypatch.setattr(in_sensing, "filter_of", lambda stage, airspace: None)
