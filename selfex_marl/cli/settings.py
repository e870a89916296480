"""Options made from a study's settings, so that each is written once: in its frozen dataclass.

A field ``stuck_threshold`` becomes ``--stuck-threshold``. Its help is the first paragraph of
the field's docstring (the string under it in the class body; the first letter lower-cased
unless the first word has capitals, the closing full stop dropped), its default the field's,
and a value given is checked by the dataclass itself (made with that value alone) while the
command line is read, so a bad one is refused like any other bad argument.

A field a settings class inherits (``start_noise``, from
:class:`~selfex_marl.experiments.common.starts.StartNoise`) has its base's docstring; a
subclass that gives it another default may add a docstring under it, which the help adds
after a semicolon (what that default means). Checks of how fields relate (the hold-out seeds
apart from the training seeds, at most as many ``--min-evaluations`` as ``--evaluations``) go
in the dataclass's ``relations()``, called last in its ``__post_init__``: a value alone is
checked without them, and :func:`settings_from` checks them once every option is read.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from selfex_marl.cli.help import plain


@dataclass(frozen=True)
class Reads:
    """How a settings field reads from the command line."""

    parse: Callable[[str], Any]
    """The text given to the field's value (an argparse ``type``)."""
    show: Callable[[Any], str] = str
    """The field's default as the command line writes it (what ``--help`` shows)."""
    metavar: str | None = None
    """The value's name in ``--help`` (None: the option's name in capitals, or the choices)."""
    choices: tuple[Any, ...] | None = None
    """The values the option takes, listed in ``--help`` (None: any the dataclass accepts)."""
    required: bool = False
    """The command line asks for the value (the field's default is for callers of the study)."""
    repeat: bool = False
    """The option may be given again and again, each value one item of the field's tuple
    (``--arm A=... --arm B=...``); each item is checked alone as a tuple of that one item."""


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """The docstring of each field that dataclass ``cls`` itself defines with one, read from its module's source."""
    tree = ast.parse(Path(sys.modules[cls.__module__].__file__).read_text())
    body = next(node for node in tree.body if isinstance(node, ast.ClassDef) and node.name == cls.__name__).body
    return {field.target.id: doc.value.value for field, doc in zip(body, body[1:])
            if isinstance(field, ast.AnnAssign) and isinstance(field.target, ast.Name) and isinstance(doc, ast.Expr)
            and isinstance(doc.value, ast.Constant) and isinstance(doc.value.value, str)}


def option_help(cls: type, name: str) -> str:
    """The help of field ``name`` of ``cls``: its docstring as the first class of ``cls``'s bases that
    defines it wrote it, then (after a semicolon) each docstring a subclass adds where it redefines it."""
    docs = [field_docs(base)[name] for base in reversed(cls.__mro__)
            if dataclasses.is_dataclass(base) and name in field_docs(base)]
    return "; ".join(help_of(doc) for doc in docs)


def help_of(doc: str) -> str:
    """A field's docstring as its option's help (see the module's docstring)."""
    text = " ".join(doc.split("\n\n")[0].split()).removesuffix(".")
    if not any(letter.isupper() for letter in text.split(" ")[0][1:]):
        text = text[:1].lower() + text[1:]
    return plain(text)


@functools.cache
def _alone(cls: type) -> type:
    """``cls``, its ``relations()`` (if it has one) checking nothing: a value checked by itself."""
    if not hasattr(cls, "relations"):
        return cls
    return type(cls.__name__, (cls,), {"relations": lambda self: None, "__module__": cls.__module__})


def _checked(cls: type, name: str, parse: Callable[[str], Any], repeat: bool = False) -> Callable[[str], Any]:
    """``parse``, then the value refused with ``cls``'s own message if ``cls`` refuses it alone (the
    field's name that begins it left to argparse's "argument --NAME:"); ``repeat``: the value is
    one item of the field's tuple, checked as the tuple of it alone."""
    option = f"--{name.replace('_', '-')}"

    def read(text: str) -> Any:
        value = parse(text)
        try:
            _alone(cls)(**{name: (value,) if repeat else value})
        except ValueError as exc:
            message = str(exc)
            for prefix in (f"{option}: ", f"{option} ", f"{name} "):
                message = message.removeprefix(prefix)
            raise argparse.ArgumentTypeError(message) from None
        return value

    read.__name__ = getattr(parse, "__name__", name)  # argparse's "invalid int value: ..."
    return read


def add_settings(parser: argparse.ArgumentParser, cls: type, reads: Mapping[str, Reads], *,
                 context: str = "") -> None:
    """Adds an option for each field of settings dataclass ``cls`` that ``reads`` names, in its order.

    Args:
        reads: each field's name and how it reads from the command line.
        context: put before each help, e.g. ``"with --space family: "``.
    """
    defaults = {field.name: field.default for field in dataclasses.fields(cls)}
    for name, how in reads.items():
        if how.repeat:  # given n times: a list of n items (none given: empty, the field's default then)
            parser.add_argument(f"--{name.replace('_', '-')}", dest=name, action="append",
                                type=_checked(cls, name, how.parse, repeat=True), default=[], metavar=how.metavar,
                                choices=how.choices, required=how.required, help=context + option_help(cls, name))
            continue
        default = None if how.required or defaults[name] is None else how.show(defaults[name])
        parser.add_argument(f"--{name.replace('_', '-')}", dest=name, type=_checked(cls, name, how.parse),
                            default=default, metavar=how.metavar, choices=how.choices, required=how.required,
                            help=context + option_help(cls, name))


def settings_from(cls: type, args: argparse.Namespace, **values: Any) -> Any:
    """``cls`` made from the options that are its fields (those ``args`` has), ``values`` over them:
    every check of ``cls``, its ``relations()`` too. A repeated option's list is the field's tuple
    (none given: the field's default).

    Raises:
        ValueError: ``cls`` refuses the settings (``selfex`` prints why, exit 2).
    """
    given = {}
    for field in dataclasses.fields(cls):
        if hasattr(args, field.name):
            value = getattr(args, field.name)
            if isinstance(value, list):  # a repeated option (add_settings's Reads(repeat=True))
                value = tuple(value) if value else field.default
            given[field.name] = value
    return cls(**{**given, **values})
