"""``selfex --help`` and every sub-command's ``--help`` explain themselves."""

from __future__ import annotations

import argparse
import re
import subprocess
import sys

import pytest

from selfex_marl.cli import build_parser
from selfex_marl.cli.help import COMMANDS

MARKUP = re.compile(r"``|:[a-z]+:`")


def subcommand(name: str) -> argparse.ArgumentParser:
    """Sub-command ``name``'s full parser (the others are listed but not loaded)."""
    (action,) = [a for a in build_parser(name)._actions if isinstance(a, argparse._SubParsersAction)]
    return action.choices[name]


def test_help_lists_every_command_without_importing_one():
    code = ("import sys; from selfex_marl.cli import main; main(['--help']); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('numpy', 'mujoco', 'rerun', 'optuna', "
            "'matplotlib') or m.startswith('selfex_marl.cli.') and m not in ('selfex_marl.cli.main', 'selfex_marl.cli.help')))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert all(re.search(rf"^ +{name}\b", done.stdout, re.MULTILINE) for name in COMMANDS)
    assert done.stdout.strip().splitlines()[-1] == "[]"


@pytest.mark.parametrize("name", [None, *COMMANDS])
def test_every_option_has_help_and_its_default(name):
    parser = build_parser() if name is None else subcommand(name)
    text = parser.format_help()
    assert not MARKUP.search(text), f"docstring markup in {name or 'selfex'} --help"
    for action in parser._actions:
        if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):
            continue
        assert action.help, f"{name} {action.option_strings} has no help"
        shown = parser._get_formatter()._get_help_string(action) % vars(action)
        if action.default not in (None, False, []) and not action.required:
            assert f"(default: {action.default})" in shown, f"{name} {action.option_strings} hides its default"


@pytest.mark.parametrize("name", COMMANDS)
def test_each_help_ends_with_an_example_of_itself(name):
    lines = subcommand(name).format_help().rstrip().splitlines()
    examples = lines[lines.index(next(line for line in lines if line.startswith("example"))) + 1:]
    assert examples and all(line.strip().startswith(f"selfex {name}") or line.strip().startswith("selfex --")
                            for line in examples)


def test_help_through_the_console_script_is_plain():
    result = subprocess.run([sys.executable, "-m", "selfex_marl.cli", "--help"], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 0
    assert "selfex demo" in result.stdout and not MARKUP.search(result.stdout)
    assert result.stdout.rstrip().splitlines()[-1].strip().startswith("selfex")
