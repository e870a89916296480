"""The package's layering, read from every module's imports (function-local ones too).

Floors, lowest first: the shared modules (``config``, ``patterns``, ``observation``, ``processes``,
``provenance``);
``envs`` (the world) and ``messaging``; ``agents``; ``runtime``; ``distributed`` and
``telemetry``; ``experiments`` and ``testing`` (the decentralisation kit); ``cli``. A module may import its own floor and those below.
"""

from __future__ import annotations

import ast
from pathlib import Path

import selfex_marl

PACKAGE = Path(selfex_marl.__file__).parent
FLOOR = {
    "config": 0, "patterns": 0, "observation": 0, "processes": 0, "provenance": 0, "__init__": 0,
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


def test_the_reader_sees_function_local_imports(tmp_path):
    module = tmp_path / "m.py"
    module.write_text("def f():\n    from selfex_marl.telemetry import recorder\n    import rerun\n")
    assert {"selfex_marl.telemetry", "selfex_marl.telemetry.recorder", "rerun"} <= imports_of(module)
