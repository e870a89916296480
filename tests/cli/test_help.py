"""``selfex --help`` and every sub-command's ``--help`` explain themselves."""

from __future__ import annotations

import argparse
import re
import subprocess
import sys

import pytest

from selfex_marl.cli import build_parser

MARKUP = re.compile(r"``|:[a-z]+:`")


def subcommands() -> dict[str, argparse.ArgumentParser]:
    (action,) = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(action.choices)


@pytest.mark.parametrize("name", [None, *subcommands()])
def test_every_option_has_help_and_its_default(name):
    parser = build_parser() if name is None else subcommands()[name]
    text = parser.format_help()
    assert not MARKUP.search(text), f"docstring markup in {name or 'selfex'} --help"
    for action in parser._actions:
        if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):
            continue
        assert action.help, f"{name} {action.option_strings} has no help"
        shown = parser._get_formatter()._get_help_string(action) % vars(action)
        if action.default not in (None, False, []) and not action.required:
            assert f"(default: {action.default})" in shown, f"{name} {action.option_strings} hides its default"


@pytest.mark.parametrize("name", subcommands())
def test_each_help_ends_with_an_example_of_itself(name):
    lines = subcommands()[name].format_help().rstrip().splitlines()
    examples = lines[lines.index(next(line for line in lines if line.startswith("example"))) + 1:]
    assert examples and all(line.strip().startswith(f"selfex {name}") or line.strip().startswith("selfex --")
                            for line in examples)


def test_help_through_the_console_script_is_plain():
    result = subprocess.run([sys.executable, "-m", "selfex_marl.cli", "--help"], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 0
    assert "selfex demo" in result.stdout and not MARKUP.search(result.stdout)
    assert result.stdout.rstrip().splitlines()[-1].strip().startswith("selfex")
