"""The named wrappers and transforms are plain classes: a subclass of the generic adapter with
an explicit ``__init__`` signature and a docstring, defined in the module users import."""

from __future__ import annotations

import inspect

import gymnasium as gym
import pytest
from uas_sep_env.wrappers import (
    CBFActionFilter,
    GNSSDegradation,
    ObservationFilter,
    PredictiveActionFilter,
    RightOfWayActionFilter,
)
from uas_sep_env.wrappers import vector as vector_wrappers

import uas_sep_env  # noqa: F401  (registers UASSep-v0)
from uas_sep_env.stages import StageTransform, StageWrapper, VectorStageWrapper
from uas_sep_env.stages import transforms as named_transforms

SINGLE = (GNSSDegradation, ObservationFilter, CBFActionFilter, PredictiveActionFilter, RightOfWayActionFilter)
VECTOR = tuple(getattr(vector_wrappers, c.__name__) for c in SINGLE)
TRANSFORMS = tuple(getattr(named_transforms, n) for n in (
    "GNSSDegradationTransform", "ObservationFilterTransform", "CBFActionFilterTransform",
    "PredictiveFilterTransform", "RightOfWayFilterTransform"))


CASES = [*((c, StageWrapper) for c in SINGLE), *((c, VectorStageWrapper) for c in VECTOR),
         *((c, StageTransform) for c in TRANSFORMS)]


@pytest.mark.parametrize(("cls", "base"), CASES)
def test_a_plain_class(cls: type, base: type) -> None:
    assert isinstance(cls, type) and issubclass(cls, base) and cls is not base
    assert "__init__" in cls.__dict__ and cls.__doc__
    first = "R" if "Degradation" in cls.__name__ else "R_max"
    params = inspect.signature(cls.__init__).parameters
    assert first in params and params[first].kind is inspect.Parameter.POSITIONAL_OR_KEYWORD
    source = inspect.getsourcefile(cls)
    assert source is not None and source.endswith(inspect.getmodule(cls).__file__.split("/")[-1])


def test_the_spec_rebuilds_a_named_wrapper() -> None:
    env = CBFActionFilter(GNSSDegradation(gym.make("UASSep-v0"), R=0.5, model="uniform"), R_max=0.4, gamma=0.3)
    stack = env.spec.additional_wrappers
    assert [w.name for w in stack][-2:] == ["GNSSDegradation", "CBFActionFilter"]
    assert stack[-2].kwargs == {"R": 0.5, "model": "uniform"} and stack[-1].kwargs == {"R_max": 0.4, "gamma": 0.3}
    rebuilt = gym.make(env.spec)
    assert type(rebuilt) is CBFActionFilter and rebuilt.stage.gamma == 0.3


def test_misuse_is_a_type_error() -> None:
    with pytest.raises(TypeError):
        GNSSDegradation(gym.make("UASSep-v0"), 0.5, "uniform")  # model is keyword-only
