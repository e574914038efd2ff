"""What the BenchMARL test modules share: the small crossing scenario and the example loader."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

from uas_sep_env.scenario import Route, Scenario

ROOT = Path(__file__).resolve().parents[2]

SCENARIO = Scenario(
    name="benchmarl-test",
    routes=(Route("we", ((-600.0, 0.0), (600.0, 0.0)), 3), Route("sn", ((0.0, -600.0), (0.0, 600.0)), 3)),
    spawn_window_s=40.0, min_spawn_spacing_m=150.0, time_limit_s=240,
)
"""One crossing, three flights a route, ~100 s episodes: spawns by 40 s and 1.2 km at the
slowest 7.5 m/s, so every flight arrives before the 240 s limit, whatever the policy."""


def load_example() -> ModuleType:
    """``examples/benchmarl_mappo.py`` as a module (its ``main(argv)`` runs it)."""
    spec = importlib.util.spec_from_file_location("benchmarl_example", ROOT / "examples" / "benchmarl_mappo.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
