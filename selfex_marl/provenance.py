"""What made a result: the versions, the code, the machine and the configuration.

Every file a command writes carries :func:`provenance` (a ``"provenance"`` entry in JSON,
a ``*.provenance.json`` sidecar beside a CSV, a user attribute of an optuna study, a
property of a rerun recording, a field of the pre-experiment cache). The versions that
change the numbers, :data:`NUMERIC_PACKAGES`, are also part of every cache and run key
(:func:`versions`), and a resumed study or ``--out`` folder made with other versions is
refused (:func:`check_versions`): MuJoCo 4.1.0 and 4.2.0 give other trajectories from the
same inputs, and a CPU other than the one that wrote a file gives other last bits.
"""

from __future__ import annotations

import functools
import hashlib
import json
import platform
import subprocess
from dataclasses import asdict, is_dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

from selfex_marl import __version__

NUMERIC_PACKAGES = ("mujoco", "numpy")
"""The libraries whose version changes the numbers: part of every cache and run key."""
ENGINE_PACKAGES = {"bullet": "pybullet"}
"""The package of each engine besides MuJoCo (``CreatureConfig.engine``): part of the keys
of that engine's runs, and of every provenance where it is installed."""

_PACKAGE_ROOT = Path(__file__).resolve().parent
_command: list[str] | None = None


def set_command(argv: list[str]) -> None:
    """Records the command line this process runs (``selfex ...``): part of :func:`provenance`."""
    global _command
    _command = list(argv)


class VersionMismatch(ValueError):
    """A resumed result was made with other versions of :data:`NUMERIC_PACKAGES`."""


def versions(engine: str = "mujoco") -> dict[str, str]:
    """``{package: version}`` of :data:`NUMERIC_PACKAGES`, as installed, and of ``engine``'s
    package if it is not MuJoCo (a Bullet run's key names PyBullet's version)."""
    found = {name: _version(name) for name in NUMERIC_PACKAGES}
    if engine in ENGINE_PACKAGES:
        found[ENGINE_PACKAGES[engine]] = _version(ENGINE_PACKAGES[engine])
    return found


def _installed_engines() -> dict[str, str]:
    """The other engines' packages that are installed, with their versions."""
    return {name: v for name in ENGINE_PACKAGES.values() if (v := _version(name)) != "not installed"}


@functools.cache  # what is installed does not change while a process runs; keys ask it for every run
def _version(name: str) -> str:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "not installed"


@functools.cache
def _git() -> dict[str, Any] | None:
    """The checkout this package runs from: commit and whether it has uncommitted changes (None if not one)."""
    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(_PACKAGE_ROOT), *args], capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()

    try:
        if Path(git("rev-parse", "--show-toplevel")).resolve() != _PACKAGE_ROOT.parent:
            return None  # installed inside some other repository (a venv in a user's project)
        return {"commit": git("rev-parse", "HEAD"), "dirty": bool(git("status", "--porcelain", "--", "."))}
    except (OSError, subprocess.SubprocessError):
        return None


@functools.cache
def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what :mod:`platform` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.partition(":")[2].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def config_digest(*configs: Any) -> str:
    """A short digest of ``configs`` (dataclasses or JSON-ready values), in order."""
    blob = json.dumps([asdict(c) if is_dataclass(c) else c for c in configs], sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def provenance(*configs: Any) -> dict[str, Any]:
    """What made a result now: this package's version and git state, Python, the numeric
    libraries, the platform and CPU, the :func:`config_digest` of ``configs`` and the command
    line (:func:`set_command`)."""
    return {
        "selfex_marl": __version__,
        "git": _git(),
        "python": platform.python_version(),
        **versions(),
        **_installed_engines(),
        "platform": platform.platform(),
        "cpu": cpu_model(),
        "config_digest": config_digest(*configs),
        **({"command": _command} if _command is not None else {}),
    }


def check_versions(recorded: dict[str, Any] | None, what: str, allow_mix: bool = False) -> None:
    """Refuses to add to ``what`` (a study, an ``--out`` folder) made with other numeric versions.

    Args:
        recorded: the versions (or a whole :func:`provenance`) stored with it; None: none
            stored (made before versions were recorded), which counts as a mismatch.
        allow_mix: accept a mismatch (``--allow-version-mix``).

    Raises:
        VersionMismatch: naming each version that differs and what to do.
    """
    if allow_mix:
        return
    now = versions()
    if recorded is None:
        differs = ["no versions recorded"]
    else:
        now.update(_installed_engines())
        both = [*NUMERIC_PACKAGES, *(name for name in ENGINE_PACKAGES.values() if name in recorded and name in now)]
        differs = [f"{name} {recorded.get(name, 'unknown')} (now {now[name]})" for name in both
                   if recorded.get(name) != now[name]]
    if differs:
        raise VersionMismatch(
            f"{what} was made with other versions: {', '.join(differs)}; its results would mix with this one's. "
            "Use a fresh --out (or --storage), install the versions it was made with, or pass "
            "--allow-version-mix to add to it anyway")


def check_study_versions(study: Any, what: str, allow_mix: bool = False) -> None:
    """:func:`check_versions` for an optuna study: its ``"provenance"`` user attribute, set
    now if it has none and no trials yet (one without but with trials counts as a mismatch).

    Raises:
        VersionMismatch: see :func:`check_versions`.
    """
    recorded = study.user_attrs.get("provenance")
    if recorded is None and not study.trials:
        recorded = versions()
    check_versions(recorded if isinstance(recorded, dict) else None, what, allow_mix)
    if "provenance" not in study.user_attrs:
        study.set_user_attr("provenance", provenance())
