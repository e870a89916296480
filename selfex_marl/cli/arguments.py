"""What the sub-commands share: argument types, and help that explains itself."""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from selfex_marl.agents.config import SelfExConfig
from selfex_marl.cli.help import COMMANDS, HelpFormatter, aliases_of, plain
from selfex_marl.cli.settings import Reads, add_settings
from selfex_marl.config import ConfigError
from selfex_marl.runtime.pre_experiment import CACHE_ENV
from selfex_marl.runtime.io import writes_in_place
from selfex_marl.runtime.registry import Controller
from selfex_marl.runtime.executor import Executor, make_executor

LOCAL_RAY = "local"
"""``--ray`` without an address: start a Ray instance on this machine."""


def int_at_least(low: int) -> Callable[[str], int]:
    """An argparse ``type``: an int >= ``low``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an int >= {low}, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {value}")
        return value

    return parse


positive_int = int_at_least(1)
"""``--intervals``, ``--runs``, ``--workers``, ``--trials`` ..."""
non_negative_int = int_at_least(0)
"""``--seed``."""


def path_argument(text: str) -> Path:
    """An argparse ``type``: a non-empty path (``--json ""`` would otherwise mean "no output")."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f"must be a path, got {text!r}")
    return Path(text)


def check_distinct_outputs(outputs: Mapping[str, str | os.PathLike | None]) -> None:
    """Refuses two options that would write one file (``--json X --rrd X``: one output lost).

    ``outputs`` maps option names to paths (None: not given). Paths are compared after
    resolving symlinks, and hard links by inode; devices and ``/dev/stdout`` may repeat.

    Raises:
        ValueError: naming both options and the path.
    """
    seen: dict[tuple, str] = {}
    for option, path in outputs.items():
        if path is None or writes_in_place(path):
            continue
        real = os.path.realpath(path)
        try:
            status = os.stat(real)
            identity: tuple = (status.st_dev, status.st_ino)
        except OSError:  # not there (yet): the path is its identity
            identity = (real,)
        if identity in seen:
            raise ValueError(f"{seen[identity]} and {option} name the same file {str(path)!r}: one would be lost")
        seen[identity] = option


def json_object(text: str) -> dict:
    """An argparse ``type``: a JSON object (``--controller-config '{"coupling": 0.5}'``)."""
    try:
        value = json.loads(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"must be a JSON object, got {text!r}: {exc}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"must be a JSON object, got {type(value).__name__} {text!r}")
    return value


def add_command(subparsers: argparse._SubParsersAction, name: str, *, examples: Sequence[str],
                description: str | None = None) -> argparse.ArgumentParser:
    """Adds sub-command ``name``: its :data:`COMMANDS` line in ``selfex --help``, ``examples`` at the
    end of its own help.

    Args:
        subparsers: the ``selfex`` parser's sub-parsers.
        name: the sub-command, a key of :data:`COMMANDS`.
        examples: command lines shown under "examples:", each starting with ``selfex``.
        description: what ``selfex NAME --help`` says first (docstring markup is removed; default: the summary).
    """
    summary = COMMANDS[name][1]
    label = "example:" if len(examples) == 1 else "examples:"
    return subparsers.add_parser(
        name, help=summary, aliases=aliases_of(name), description=plain(description or summary),
        formatter_class=HelpFormatter,
        epilog="\n  ".join([label, *examples]),
    )


def add_controller(parser: argparse.ArgumentParser, *, required: bool = False) -> None:
    """Adds ``--controller NAME`` and ``--controller-config JSON``: which controller runs and its options
    (``selfex run``'s, and every command that runs one controller as it does)."""
    from selfex_marl.agents.unit_agents import OPEN_LOOP
    from selfex_marl.runtime import CONTROLLERS

    parser.add_argument("--controller", metavar="NAME", required=required, default=None if required else "selfex",
                        help=f"a built-in ({', '.join(c for c in CONTROLLERS if c != OPEN_LOOP)}; selfex: a SelfEx "
                             "lymphnode per unit, TypeK: a pattern of Table 1, learned: the network of "
                             "docs/learned.md), an installed entry point in the group selfex_marl.controllers, "
                             "or package.module:factory (see docs/controllers.md)")
    parser.add_argument("--controller-config", metavar="JSON", type=json_object, default={},
                        help="the controller's options, a JSON object (what its factory gets as options)")


def add_cache_dir(parser: argparse.ArgumentParser) -> None:
    """Adds ``--cache-dir``, the pre-experiment's cache folder."""
    parser.add_argument("--cache-dir", type=path_argument, metavar="DIR",
                        help=f"pre-experiment cache folder (none given: ${CACHE_ENV}, else ~/.cache/selfex-marl)")


def controller_options(controller: Controller, args: argparse.Namespace, strict: bool = True) -> dict[str, Any]:
    """The options a run of ``controller`` gets: the run-wide settings it takes (its
    ``run_options``: ``--selfex``/``--selfex-config``, ``--cache-dir``, ``--repertoires``),
    then ``--controller-config`` over them.

    Args:
        strict: refuse a setting given on the command line that ``controller`` does not
            take (a command running one controller); else leave it out (several controllers).

    Raises:
        ValueError: (``strict``) a setting given that ``controller`` does not take.
    """
    given = {"selfex": bool(args.selfex or args.selfex_config_file), "cache_dir": args.cache_dir is not None,
             "repertoires": getattr(args, "repertoires", None) is not None}
    offered = {"selfex": asdict(args.selfex_config),
               "cache_dir": None if args.cache_dir is None else str(args.cache_dir),
               "repertoires": None if not given["repertoires"] else str(args.repertoires)}
    refused = sorted(name for name, was_given in given.items() if was_given and not controller.takes(name)
                     and name != "cache_dir")  # --cache-dir is harmless where unused
    if refused and strict:
        flags = {"selfex": "--selfex/--selfex-config", "repertoires": "--repertoires"}
        raise ValueError(f"controller {controller.name!r} does not take {', '.join(flags[n] for n in refused)}")
    taken = {name: value for name, value in offered.items() if value is not None and controller.takes(name)}
    return {**taken, **getattr(args, "controller_config", {})}


def read_selfex_fields(path: Path, option: str, *, bare: bool) -> dict[str, Any]:
    """The SelfEx fields a file holds: the ``"selfex"`` object of a ``best.json`` of ``selfex
    search``, or (``bare``) a JSON object of the fields themselves.

    Raises:
        ValueError: the file cannot be read, is not JSON, or holds no such object; the message names ``option``.
    """
    where = f"{option} {str(path)!r}"
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise ValueError(f"{where} cannot be read: {exc.strerror or exc}") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"{where} is not JSON: {exc}") from None
    if isinstance(data, dict) and isinstance(data.get("selfex"), dict):
        return dict(data["selfex"])
    if bare and isinstance(data, dict) and "selfex" not in data:
        return {key: value for key, value in data.items() if key != "provenance"}
    raise ValueError(f"{where} is not a best.json of selfex search: no \"selfex\" object"
                     + ("" if not bare else ", and not an object of SelfEx fields"))


START_NOISE = Reads(float, metavar="SCALE")
"""How ``--start-noise`` reads: the field ``start_noise`` of every study's settings that sets the
starts (:class:`~selfex_marl.experiments.common.starts.StartNoise`, where its help is written)."""


def add_start_noise(parser: argparse.ArgumentParser, settings: type) -> None:
    """Adds ``--start-noise``, the field ``start_noise`` of ``settings`` (a
    :class:`~selfex_marl.experiments.common.starts.StartNoise`): its help, default and check are there."""
    add_settings(parser, settings, {"start_noise": START_NOISE})


def check_start_noise_alone(args: argparse.Namespace) -> None:
    """Refuses ``--physics reset_noise_scale`` beside a command that sets the starts with ``--start-noise``.

    Raises:
        ValueError: naming the command and what to drop.
    """
    if any(name == "reset_noise_scale" for name, _ in args.physics):
        raise ValueError(f"{args.command} sets the starts with --start-noise; drop --physics reset_noise_scale")


def read_best_selfex(path: Path) -> SelfExConfig:
    """The SelfEx constants of a ``best.json`` of ``selfex search`` (its ``"selfex"`` object).

    Raises:
        ValueError: the file cannot be read, is not JSON, has no ``"selfex"`` object, or
            that names an unknown field or an invalid value; the message names ``--best``.
    """
    fields = read_selfex_fields(path, "--best", bare=False)
    try:
        return SelfExConfig.from_dict(fields)
    except ConfigError as exc:
        raise ValueError(f"--best {str(path)!r}: {exc}") from None


def best_selfex(text: str) -> SelfExConfig:
    """An argparse ``type``: ``--best``, the constants of a best.json (:func:`read_best_selfex`)."""
    try:
        return read_best_selfex(Path(text))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def seed_list(text: str) -> tuple[int, ...]:
    """An argparse ``type``: ``0,1,2`` or ``10-19`` (or both, comma-separated), distinct ints >= 0."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            low, sep, high = part.strip().partition("-")
            seeds += list(range(int(low), int(high) + 1)) if sep else [int(low)]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seeds like 0,1,2 or 10-19, got {text!r}") from None
    if not seeds or min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"seeds must be distinct ints >= 0, got {text!r}")
    return tuple(seeds)


def seed_text(seeds: Sequence[int]) -> str:
    """``seeds`` as :func:`seed_list` reads them, each run of consecutive seeds as ``LOW-HIGH``."""
    runs: list[list[int]] = []
    for seed in seeds:
        if runs and seed == runs[-1][-1] + 1:
            runs[-1][1:] = [seed]
        else:
            runs.append([seed])
    return ",".join("-".join(map(str, run)) for run in runs)


def add_executor_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds ``--workers`` and ``--ray [ADDRESS]`` (see :mod:`selfex_marl.runtime.executor`)."""
    parser.add_argument("--workers", type=positive_int, default=None,
                        help=f"runs at once (none given: all cores, {os.cpu_count()}; with --ray ADDRESS the cluster's CPUs)")
    parser.add_argument("--ray", nargs="?", const=LOCAL_RAY, default=None, metavar="ADDRESS",
                        help="run on Ray (pip install 'selfex-marl[ray]'): a local instance, or the cluster at ADDRESS")


def executor_from(args: argparse.Namespace) -> Executor:
    """The executor ``--workers`` and ``--ray`` ask for."""
    return make_executor(args.workers, "" if args.ray == LOCAL_RAY else args.ray)
