"""Shared fixtures: hand-built scenarios with deterministic spawn times."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

FAST = ("filters/", "test_core.py", "test_layout.py", "test_geometries.py", "test_validation.py",
        "test_sensing.py", "test_scenario.py", "test_cost.py", "test_buffers.py", "test_kernels.py",
        "test_outcome_kernel.py", "test_host_state.py", "test_simulation_parts.py",
        "test_scenario_generator.py", "experiments/test_stats.py", "experiments/test_spec.py")
"""The fast subset (``pytest -m "not slow"``): the unit tests of the simulator, sensing, kernels
and safety math, paths relative to ``tests/``. Everything else (env episodes, adapters,
stages, training, experiments, examples, docs, installs) is marked ``slow``; a new test file
is slow until listed here."""


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    root = Path(__file__).resolve().parent
    for item in items:
        path = Path(str(item.fspath)).resolve()
        relative = path.relative_to(root).as_posix() if path.is_relative_to(root) else path.name
        if not relative.startswith(FAST):
            item.add_marker(pytest.mark.slow)

from uas_sep_env.scenario import Route, Scenario  # noqa: E402


def simultaneous(*routes: tuple[tuple[float, float], ...], time_limit_s: int = 2000,
                 flights: int = 1) -> Scenario:
    """Routes with ``flights`` flights each; with one flight per route every flight spawns
    at t = 0 (a 1 s window admits only time 0); with two, they spawn at 0 and 20 s."""
    gap = 20  # ceil(150 m / 7.5 m/s)
    window = 1.0 if flights == 1 else float(gap * (flights - 1))
    return Scenario(
        name="test",
        routes=tuple(Route(f"r{i}", pts, flights) for i, pts in enumerate(routes)),
        spawn_window_s=window, min_spawn_spacing_m=150.0, time_limit_s=time_limit_s,
    )


QUICK = Scenario(
    name="quick",
    routes=(Route("we", ((-1000.0, 0.0), (1000.0, 0.0)), 3),
            Route("sn", ((0.0, -1000.0), (0.0, 1000.0)), 3),
            Route("merge", ((-800.0, -800.0), (0.0, 0.0), (0.0, 1000.0)), 2)),
    spawn_window_s=40.0, min_spawn_spacing_m=150.0, time_limit_s=260,
)
"""Crossing and merging at the origin within seconds; episodes short enough to autoreset."""


@pytest.fixture
def tiny_scenario() -> Scenario:
    """Two crossing 2 km routes, three flights each: a quick full episode."""
    return Scenario(
        name="tiny",
        routes=(Route("we", ((-1000.0, 0.0), (1000.0, 0.0)), 3),
                Route("sn", ((0.0, -1000.0), (0.0, 1000.0)), 3)),
        spawn_window_s=120.0, min_spawn_spacing_m=150.0, time_limit_s=600,
    )


@pytest.fixture
def cli_error(capsys: pytest.CaptureFixture[str]):  # type: ignore[no-untyped-def]
    """Run ``uas-sep argv``; check exit status 2 and exactly one line ``uas-sep <command>:
    error: ...`` on stderr (no traceback, no usage block); return that line."""
    from uas_sep_env.apps.cli import main

    def run(argv: list[str], command: str) -> str:
        try:
            rc = main(argv)
        except SystemExit as exc:  # argparse's own exit, before the fix
            rc = exc.code
        err = capsys.readouterr().err
        lines = err.strip().splitlines()
        assert rc == 2, err
        assert len(lines) == 1, err
        assert lines[0].startswith(f"uas-sep {command}: error: " if command else "uas-sep: error: "), err
        return lines[0]

    return run
