"""The package's import graph: no import cycles, and every import points down the declared
layers (kernels < simulator < filters/stages < adapters < baselines < applications).

Imports are read with :mod:`ast` from every module of the installed tree (``uas_sep_env/``,
``wrappers/`` as ``uas_sep_env.wrappers``, ``baselines/`` as ``uas_sep_env.baselines``), at
module level and inside functions alike: a lazy import is still a dependency.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"uas_sep_env": ROOT / "uas_sep_env", "uas_sep_env.wrappers": ROOT / "wrappers",
            "uas_sep_env.baselines": ROOT / "baselines"}

LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("kernels", ("constants", "validation", "layout", "rng", "keys", "bounds", "config", "files",
                 "agent_observation", "routes", "zones", "scenario", "scenario_density", "scenario_generator",
                 "scenarios", "reward", "cost",
                 *(f"simulator.{m}" for m in ("motion_kernel", "outcome_kernel", "safety_kernel", "sensing_kernel",
                                              "worst_case_kernel", "aircraft_kernel", "draw_kernel", "dynamics",
                                              "host_state", "buffers", "schedule")),
                 "filters.params", "filters.pairs", "filters.barrier", "filters.pair_kernel", "filters.plan_kernel")),
    ("simulator", ("simulator",)),  # core, sensing, safety and the sensing pass's stage forms
    ("policies", ("baselines",)),  # the policy registry included: its adapters' loaders are entry points
    ("filters/stages", ("filters", "stages")),
    ("adapters", ("adapters", "wrappers", "checkpoints")),
    ("evaluation", ("apps.evaluation",)),
    ("training", ("apps.training",)),
    ("experiments", ("apps.experiments",)),
    ("leaderboard, animation, demo", ("apps.evaluation.benchmark", "apps.animation", "apps.demo")),
    ("command line", ("apps", "apps.cli", "apps.evaluation.cli", "apps.evaluation.trace_cli", "apps.experiments.cli")),
    ("package root", ("__init__",)),
)
"""Each layer's modules, by dotted name under ``uas_sep_env`` (a name covers its submodules;
the longest matching name decides; ``__init__`` is the package root, the public facade). A
module may import its own layer and the layers before it, never a later one."""

FACADES = {"uas_sep_env.filters": "re-exports the standalone filters and TorchRL transforms of "
                                   "uas_sep_env.stages (lazily) under their documented names"}
"""Package ``__init__`` modules whose lazy names re-export a higher layer for users: exempt
from the layer rule (their imports still count for cycles)."""

KNOWN: dict[tuple[str, str], str] = {}
"""Upward imports still to remove, ``(module, target)``: why each is there. The test fails
when one of them is gone too (then delete it here)."""

KNOWN_CYCLE_EDGES: dict[tuple[str, str], str] = {}
"""Imports left out of the cycle check, each closing a cycle still to break: why. The test
fails when one of them is gone (then delete it here)."""


def _modules() -> dict[str, Path]:
    found: dict[str, Path] = {}
    for package, folder in PACKAGES.items():
        for path in folder.rglob("*.py"):
            parts = list(path.relative_to(folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            if package == "uas_sep_env" and parts[:1] in (["wrappers"], ["baselines"]):
                continue
            found[".".join([package, *parts])] = path
    return found


MODULES = _modules()


def _target(module: str, node: ast.ImportFrom, is_package: bool) -> str:
    if node.level == 0:
        return node.module or ""
    base = module.split(".")[: None if is_package else -1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(module: str) -> set[tuple[str, int]]:
    """``(imported module, line)`` of every import of ``module`` (module and function level)."""
    path = MODULES[module]
    out: set[tuple[str, int]] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update((a.name, node.lineno) for a in node.names if a.name in MODULES)
        elif isinstance(node, ast.ImportFrom):
            target = _target(module, node, path.name == "__init__.py")
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                if sub in MODULES:
                    out.add((sub, node.lineno))
                elif target in MODULES:
                    out.add((target, node.lineno))
    return out


GRAPH = {module: _imports(module) for module in MODULES}


def _layer(module: str) -> int:
    name = module.removeprefix("uas_sep_env").removeprefix(".") or "__init__"
    best, rank = -1, None
    for k, (_, names) in enumerate(LAYERS):
        for prefix in names:
            if (name == prefix or name.startswith(prefix + ".")) and len(prefix) > best:
                best, rank = len(prefix), k
    if rank is None:
        raise AssertionError(f"{module} is in no layer of LAYERS; add it where it belongs")
    return rank


def _cycles() -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []
    counter = 0
    graph = {m: sorted(w for w, _ in targets if (m, w) not in KNOWN_CYCLE_EDGES) for m, targets in GRAPH.items()}
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(graph[start]))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, successors = work[-1]
            advanced = False
            for nxt in successors:
                if nxt not in index:
                    index[nxt] = low[nxt] = counter
                    counter += 1
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(graph[nxt])))
                    advanced = True
                    break
                if nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
            if advanced:
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    components.append(sorted(component))
    return components


def test_the_graph_is_read() -> None:
    assert "uas_sep_env.simulator.core" in MODULES and "uas_sep_env.wrappers" in MODULES
    assert any(target == "uas_sep_env.layout" for target, _ in GRAPH["uas_sep_env.simulator.core"])


def test_no_import_cycles() -> None:
    cycles = _cycles()
    detail = [f"{c}: " + "; ".join(f"{m} -> {t} (line {line})" for m in c for t, line in sorted(GRAPH[m])
                                   if t in c) for c in cycles]
    assert not cycles, "import cycles:\n" + "\n".join(detail)
    edges = {(m, t) for m, targets in GRAPH.items() for t, _ in targets}
    assert set(KNOWN_CYCLE_EDGES) <= edges, f"gone, remove: {sorted(set(KNOWN_CYCLE_EDGES) - edges)}"


def _layer_name(module: str) -> str:
    return LAYERS[_layer(module)][0]


def test_imports_point_down_the_layers() -> None:
    upward = {(module, target): line for module, targets in sorted(GRAPH.items()) if module not in FACADES
              for target, line in sorted(targets) if _layer(target) > _layer(module)}
    new = [f"{m} ({_layer_name(m)}) -> {t} ({_layer_name(t)}), line {line}"
           for (m, t), line in upward.items() if (m, t) not in KNOWN]
    assert not new, "upward imports:\n" + "\n".join(new)
    assert set(KNOWN) <= set(upward), f"no longer upward, remove from KNOWN: {sorted(set(KNOWN) - set(upward))}"


@pytest.mark.parametrize("cycle", [("a", "b"), ("a", "b", "c")])
def test_a_cycle_is_found(cycle: tuple[str, ...], monkeypatch: pytest.MonkeyPatch) -> None:
    graph = {f"x.{m}": {(f"x.{cycle[(k + 1) % len(cycle)]}", 1)} for k, m in enumerate(cycle)}
    monkeypatch.setattr(f"{__name__}.GRAPH", graph)
    assert _cycles() == [sorted(graph)]


def test_the_version_is_pyprojects() -> None:
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11

    import uas_sep_env
    from uas_sep_env.constants import PACKAGE_VERSION

    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    assert uas_sep_env.__version__ == PACKAGE_VERSION == project["version"]
