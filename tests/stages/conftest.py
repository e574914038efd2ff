"""Fixtures shared by the stage tests."""

from __future__ import annotations

import pytest

from uas_sep_env.filters import pair_kernel


@pytest.fixture
def gathers(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Counts the fused kernels' gather passes (one element per call)."""
    calls: list[int] = []
    original = pair_kernel.gather_pairs

    def counted(*args, **kwargs):  # type: ignore[no-untyped-def]
        calls.append(1)
        return original(*args, **kwargs)

    monkeypatch.setattr(pair_kernel, "gather_pairs", counted)
    return calls
