"""Controllers found by name: the built-ins, installed entry points, and ``module:factory``.

:func:`resolve_controller` turns what a user typed (``selfex run --controller NAME``) into
a factory of the public API (:mod:`selfex_marl.agents.controller`), in this order:

1. a built-in: ``selfex``, a Table 1 pattern ``Type1`` .. ``Type5``, ``open-loop``
   (given per-unit forces, ``options["forces"]``), or ``learned`` (a shared network per
   cube, :mod:`selfex_marl.runtime.learned`);
2. an entry point of an installed package in the group ``selfex_marl.controllers``
   (``[project.entry-points."selfex_marl.controllers"] NAME = "package.module:make_agents"``);
3. ``package.module:factory``: a factory importable from ``sys.path``, unpackaged.

A built-in name wins over an entry point of the same name.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points

from typing import Any

from selfex_marl.agents.controller import ControllerFactory
from selfex_marl.agents.unit_agents import OPEN_LOOP, PatternFactory, make_open_loop_agents
from selfex_marl.config import CreatureConfig
from selfex_marl.patterns import PATTERN_NAMES
from selfex_marl.runtime.learned import LearnedController
from selfex_marl.runtime.selfex import SelfExController

ENTRY_POINT_GROUP = "selfex_marl.controllers"
"""The entry point group a package registers its controllers in."""
BUILTIN: dict[str, ControllerFactory] = {
    "selfex": SelfExController(), **{p: PatternFactory(p) for p in PATTERN_NAMES}, OPEN_LOOP: make_open_loop_agents,
    "learned": LearnedController(),
}
"""The controllers of this package, by name."""


class UnknownController(ValueError):
    """A controller name that is not a built-in, not an entry point, and not a loadable ``module:factory``."""


@dataclass(frozen=True)
class Controller:
    """A controller resolved from its name."""

    name: str
    """The name it was asked for (what ``selfex run --controller`` and the results show)."""
    factory: ControllerFactory
    """``make_agents(agent_ids, topology, seed, options) -> {id: agent}``."""
    source: str
    """Where it came from: ``"built-in"``, ``"entry point <value> (<distribution>)"`` or ``"module:factory"``."""

    def takes(self, option: str) -> bool:
        """Whether the factory takes the run-wide setting ``option`` (its ``run_options``)."""
        return option in getattr(self.factory, "run_options", ())

    def shows(self, trait: str) -> bool:
        """Whether its agents' reports carry ``trait`` for a recording (its ``telemetry``)."""
        return trait in getattr(self.factory, "telemetry", ())

    def prepare(self, physics: CreatureConfig, options: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """The options its agents get: the factory's ``prepare(physics, options)``, or ``options`` itself."""
        prepare = getattr(self.factory, "prepare", None)
        options = dict(options or {})
        return dict(prepare(physics, options)) if prepare is not None else options


def _entry_points() -> dict[str, EntryPoint]:
    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def available_controllers() -> dict[str, str]:
    """Every controller name that resolves without ``module:factory``: name -> where from."""
    found = {name: "built-in" for name in BUILTIN}
    for name, ep in sorted(_entry_points().items()):
        found.setdefault(name, _describe(ep))
    return found


def _describe(ep: EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    return f"entry point {ep.value}" + (f" ({dist.name})" if dist is not None else "")


def resolve_controller(name: str) -> Controller:
    """Returns the controller called ``name`` (see the module docstring for the order).

    Raises:
        UnknownController: no such controller, or it could not be loaded, or what was
            found is not callable (each with the reason and the names known).
    """
    if not isinstance(name, str) or not name:
        raise UnknownController(f"a controller name must be a non-empty string, got {name!r}")
    if name in BUILTIN:
        return Controller(name, BUILTIN[name], "built-in")
    found = _entry_points()
    if name in found:
        ep = found[name]
        source = _describe(ep)
        try:
            factory = ep.load()
        except Exception as exc:  # noqa: BLE001 - any import error is the user's to see, with its cause
            raise UnknownController(f"controller {name!r} ({source}) could not be loaded: "
                                    f"{type(exc).__name__}: {exc}") from exc
        return _checked(name, factory, source)
    if ":" in name:
        module_name, _, attribute = name.partition(":")
        try:
            factory = importlib.import_module(module_name)
            for part in attribute.split("."):
                factory = getattr(factory, part)
        except Exception as exc:  # noqa: BLE001 - a module that raises or does not parse, as for entry points
            raise UnknownController(f"controller {name!r} could not be loaded: {type(exc).__name__}: {exc}") from exc
        return _checked(name, factory, "module:factory")
    known = ", ".join(available_controllers())
    raise UnknownController(
        f"unknown controller {name!r}; known: {known}; or give an installed package's entry point in "
        f"{ENTRY_POINT_GROUP!r}, or 'package.module:factory'"
    )


def _checked(name: str, factory: object, source: str) -> Controller:
    if not callable(factory):
        raise UnknownController(f"controller {name!r} ({source}) is a {type(factory).__name__}, not a factory "
                                "make_agents(agent_ids, topology, seed, options)")
    return Controller(name, factory, source)  # type: ignore[arg-type]
