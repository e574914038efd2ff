"""``from uas_sep_env.stages import *`` gives every name ``__all__`` lists."""

from __future__ import annotations

import uas_sep_env.stages as stages


def test_star_import_gives_every_listed_name() -> None:
    namespace: dict[str, object] = {}
    exec("from uas_sep_env.stages import *", namespace)  # noqa: S102 - the statement under test
    assert set(stages.__all__) <= set(namespace)
    assert namespace["StageTransform"] is stages.StageTransform
    assert namespace["VectorStageWrapper"].__module__ == "uas_sep_env.stages.vector"


def test_every_listed_name_resolves() -> None:
    for name in stages.__all__:
        assert getattr(stages, name) is not None, name
