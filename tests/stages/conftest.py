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


POST_HOC_FILTER_KERNELS = ("paper_worst_case_pairs", "cbf_slack_pairs")
"""The post-hoc kernels of the paper-solver observation and CBF filters."""


@pytest.fixture
def filter_calls(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Counts the post-hoc filter kernels' calls (one name per call)."""
    calls: list[str] = []
    for name in POST_HOC_FILTER_KERNELS:
        original = getattr(pair_kernel, name)

        def counted(*args, _original=original, _name=name, **kwargs):  # type: ignore[no-untyped-def]
            calls.append(_name)
            return _original(*args, **kwargs)

        monkeypatch.setattr(pair_kernel, name, counted)
    return calls
