"""Options made from a study's settings, so that each is written once: in its frozen dataclass.

A field ``stuck_threshold`` becomes ``--stuck-threshold``. Its help is the first paragraph of
the field's docstring (the string under it in the class body; the first letter lower-cased
unless the first word has capitals, the closing full stop dropped), its default the field's,
and a value given is checked by the dataclass itself (made with that value alone) while the
command line is read, so a bad one is refused like any other bad argument.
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
    """The value's name in ``--help`` (None: the option's name in capitals)."""


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """The docstring of each field of dataclass ``cls`` that has one, read from its module's source."""
    tree = ast.parse(Path(sys.modules[cls.__module__].__file__).read_text())
    body = next(node for node in tree.body if isinstance(node, ast.ClassDef) and node.name == cls.__name__).body
    return {field.target.id: doc.value.value for field, doc in zip(body, body[1:])
            if isinstance(field, ast.AnnAssign) and isinstance(field.target, ast.Name) and isinstance(doc, ast.Expr)
            and isinstance(doc.value, ast.Constant) and isinstance(doc.value.value, str)}


def help_of(doc: str) -> str:
    """A field's docstring as its option's help (see the module's docstring)."""
    text = " ".join(doc.split("\n\n")[0].split()).removesuffix(".")
    if not any(letter.isupper() for letter in text.split(" ")[0][1:]):
        text = text[:1].lower() + text[1:]
    return plain(text)


def _checked(cls: type, name: str, parse: Callable[[str], Any]) -> Callable[[str], Any]:
    """``parse``, then the value refused with ``cls``'s own message if ``cls`` refuses it (the
    field's name that begins it left to argparse's "argument --NAME:")."""
    option = f"--{name.replace('_', '-')}"

    def read(text: str) -> Any:
        value = parse(text)
        try:
            cls(**{name: value})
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
    docs = field_docs(cls)
    defaults = {field.name: field.default for field in dataclasses.fields(cls)}
    for name, how in reads.items():
        default = defaults[name]
        parser.add_argument(f"--{name.replace('_', '-')}", dest=name, type=_checked(cls, name, how.parse),
                            default=None if default is None else how.show(default), metavar=how.metavar,
                            help=context + help_of(docs[name]))


def settings_from(cls: type, args: argparse.Namespace, **values: Any) -> Any:
    """``cls`` made from the options that are its fields (those ``args`` has), ``values`` over them.

    Raises:
        ValueError: ``cls`` refuses the settings (``selfex`` prints why, exit 2).
    """
    given = {field.name: getattr(args, field.name) for field in dataclasses.fields(cls) if hasattr(args, field.name)}
    return cls(**{**given, **values})
