"""The examples in the wrapper and filter docstrings run."""

from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = ["uas_sep_env.wrappers", "uas_sep_env.wrappers.gnss_degradation",
           "uas_sep_env.wrappers.observation_filter", "uas_sep_env.wrappers.cbf_action_filter",
           "uas_sep_env.wrappers.vector", "uas_sep_env.wrappers.predictive_action_filter",
           "uas_sep_env.wrappers.safety_gymnasium",
           "uas_sep_env.stages.standalone",
           "uas_sep_env.stages.transforms"]


@pytest.mark.parametrize("name", MODULES)
def test_doctests(name: str) -> None:
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
