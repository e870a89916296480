"""The package's layering, read from every module's imports (function-local ones too).

Floors, lowest first: the shared modules (``config``, ``energy``, ``patterns``, ``observation``, ``processes``,
``provenance``);
``envs`` (the world) and ``messaging``; ``agents``; ``runtime``; ``distributed`` and
``telemetry``; ``experiments`` and ``testing`` (the decentralisation kit); ``cli``. A module may import its own floor and those below.
Inside ``experiments``, each study (a sub-package or a one-module study) stands on ``experiments.common``
and imports no other study.
"""

from __future__ import annotations

import ast
from pathlib import Path

import selfex_marl

PACKAGE = Path(selfex_marl.__file__).parent
FLOOR = {
    "config": 0, "energy": 0, "patterns": 0, "observation": 0, "processes": 0, "provenance": 0, "__init__": 0,
    "envs": 1, "messaging": 1,
    "agents": 2,
    "runtime": 3,
    "distributed": 4, "telemetry": 4,
    "experiments": 5, "testing": 5,
    "cli": 6,
}
CONTROLLERS = {"agents", "messaging", "runtime", "distributed", "telemetry", "experiments", "cli"}


def imports_of(path: Path) -> set[str]:
    """Every module name ``path`` imports, at the top or inside a function."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


def subpackage(path: Path) -> str:
    return path.relative_to(PACKAGE).parts[0].removesuffix(".py")


def internal(name: str) -> str | None:
    """The sub-package (or top-level module) of ``selfex_marl`` that ``name`` is in, if any."""
    parts = name.split(".")
    return parts[1] if parts[0] == "selfex_marl" and len(parts) > 1 else None


MODULES = sorted(PACKAGE.rglob("*.py"))
EDGES = {(path, name) for path in MODULES for name in imports_of(path)}


def test_every_subpackage_has_a_floor():
    assert {subpackage(path) for path in MODULES} <= set(FLOOR)


def test_no_module_imports_a_floor_above_its_own():
    upward = [f"{path.relative_to(PACKAGE)} imports {name}" for path, name in EDGES
              if (target := internal(name)) in FLOOR and FLOOR[target] > FLOOR[subpackage(path)]]
    assert not upward


def test_the_world_imports_no_controller():
    assert not [(path.name, name) for path, name in EDGES
                if subpackage(path) == "envs" and internal(name) in CONTROLLERS]


def test_agents_and_messaging_stay_free_of_mujoco_and_of_what_stands_on_them():
    bad = [(str(path.relative_to(PACKAGE)), name) for path, name in EDGES
           if subpackage(path) in ("agents", "messaging")
           and (name.split(".")[0] in ("mujoco", "rerun", "gymnasium", "pettingzoo")
                or internal(name) in ("envs", "runtime", "distributed", "telemetry", "experiments", "cli"))]
    assert not bad
    assert not [path for path, name in EDGES if subpackage(path) == "messaging" and internal(name) == "agents"]


def test_only_telemetry_imports_rerun():
    assert not [str(path.relative_to(PACKAGE)) for path, name in EDGES
                if name.split(".")[0] == "rerun" and subpackage(path) != "telemetry"]


def test_no_two_subpackages_import_each_other():
    pairs = {(subpackage(path), target) for path, name in EDGES
             if (target := internal(name)) in FLOOR and target != subpackage(path)}
    assert not [(a, b) for a, b in pairs if (b, a) in pairs]


def room(path_or_name: Path | str) -> str | None:
    """The room of ``experiments`` a module is in (a study's name, or ``common``), if any."""
    if isinstance(path_or_name, Path):
        parts = path_or_name.relative_to(PACKAGE).with_suffix("").parts
    else:
        parts = tuple(path_or_name.split(".")[1:])
    return parts[1] if len(parts) > 1 and parts[0] == "experiments" and parts[1] != "__init__" else None


ROOM_EDGES = {(room(path), target) for path, name in EDGES
              if room(path) and (target := room(name)) and target != room(path)}


def test_the_shared_experiments_floor_imports_no_study():
    assert not [target for source, target in ROOM_EDGES if source == "common"]


def test_no_study_imports_another_study():
    assert not [(source, target) for source, target in ROOM_EDGES if "common" not in (source, target)]


def test_rooms_are_read_from_paths_and_names():
    assert room(PACKAGE / "experiments" / "walls" / "study.py") == "walls"
    assert room(PACKAGE / "experiments" / "demo.py") == "demo"
    assert room("selfex_marl.experiments.common.statistics") == "common"
    assert room("selfex_marl.experiments") is None and room(PACKAGE / "experiments" / "__init__.py") is None


def test_the_reader_sees_function_local_imports(tmp_path):
    module = tmp_path / "m.py"
    module.write_text("def f():\n    from selfex_marl.telemetry import recorder\n    import rerun\n")
    assert {"selfex_marl.telemetry", "selfex_marl.telemetry.recorder", "rerun"} <= imports_of(module)


def module_name(path: Path) -> str:
    """``selfex_marl.experiments.search.study`` for ``.../experiments/search/study.py`` (a package for its ``__init__``)."""
    parts = ("selfex_marl", *path.relative_to(PACKAGE).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


NAMES = {module_name(path): path for path in MODULES}


def module_graph() -> dict[str, set[str]]:
    """Each module of the package and the modules of the package it imports (``from a import b``
    counts ``a.b`` when that is a module, else ``a``)."""
    graph: dict[str, set[str]] = {name: set() for name in NAMES}
    for path, name in EDGES:
        if name in NAMES:
            graph[module_name(path)].add(name)
    for name in graph:
        graph[name].discard(name)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for target in graph[node]:
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def test_no_import_loop_between_modules():
    """No module imports, through any chain, one that imports it back (function-local imports count)."""
    # a package's __init__ importing its own modules is not a loop of the code's design
    loops = [c for c in cycles(module_graph()) if not _package_and_its_modules(c)]
    assert not loops


def _package_and_its_modules(component: list[str]) -> bool:
    packages = [n for n in component if NAMES[n].name == "__init__.py"]
    return len(packages) == 1 and all(n == packages[0] or n.startswith(packages[0] + ".") for n in component)


def test_the_loop_finder_finds_a_loop():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []
