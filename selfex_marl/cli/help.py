"""What ``selfex --help`` needs, and nothing heavy: the sub-commands' table and the help formatting.

``selfex --help`` and a command's own ``--help`` import only this and that command's module.
"""

from __future__ import annotations

import argparse
import re
import textwrap

_LITERAL = re.compile(r"``([^`]+)``")
_ROLE = re.compile(r":[a-z]+:`~?([^`]+)`")


def plain(text: str, width: int = 88) -> str:
    """A docstring as terminal text: ````x```` and ``:role:`x``` become ``x``; long lines are wrapped."""
    text = _LITERAL.sub(r"\1", _ROLE.sub(lambda m: m.group(1).rsplit(".", 1)[-1], text)).strip()
    return "\n".join(textwrap.fill(line, width) if len(line) > width else line for line in text.splitlines())


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Keeps descriptions and examples as written, and appends each option's default to its help.

    An option with no default (None, a false flag, an empty list) or a required one shows none.
    """

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if ("%(default)" in text or not action.option_strings or action.required or default is None
                or default is argparse.SUPPRESS or default is False or default == []):
            return text
        return f"{text} (default: %(default)s)"


COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("demo", "the quick start: the five patterns and SelfEx side by side, SelfEx recorded"),
    "baselines": ("baselines", "run the five pre-coded patterns (Table 2's rows)"),
    "run": ("run", "run one episode of a controller (SelfEx, a pattern, your own), measured interval by interval"),
    "unit": ("unit", "one unit's agent, joining a run on another host (selfex run --transport tcp --listen)"),
    "check-decentralised": ("check_decentralised", "check that a controller is decentralised (references, traffic, round trips, determinism, jitter, tcp)"),
    "pre-experiment": ("pre_experiment", "run (or find cached) the pre-experimental phase"),
    "calibrate": ("calibrate", "search the physics constants so the patterns match Table 2's avgΔS"),
    "reproduce": ("reproduce", "the paper's experiments: Table 2, Figures 5-7, ablations, walls (resumable)"),
    "ensemble": ("ensemble", "Table 2's ranking and the headline's verdict on an ensemble of plausible physics (resumable)"),
    "search": ("search", "search SelfEx's constants and readings: the headline as a constrained objective, or a Pareto front"),
    "fixed-mix": ("fixed_mix", "offline CMA-ES search for the best fixed mix of Table 1's pieces at EnC_tot <= 10, "
                  "over several starts, until it stalls"),
    "train": ("train", "train the learned modular controller (one network per cube, talking to its neighbours) by CMA-ES"),
    "compare-learned": ("compare_learned", "the learned policies on the same starts: the energy budget, what talking "
                        "is worth, against every other controller, at every length (resumable)"),
    "walls": ("walls", "obstacle avoidance over seeds: SelfEx (default and best config) beside each pattern"),
}
"""Each sub-command: its module under ``selfex_marl.cli`` (imported only when it runs, or for its
``--help``) and its line in ``selfex --help``."""

ALIASES: dict[str, str] = {"upper-bound": "fixed-mix"}
"""Earlier names of commands, still accepted: each maps to its command."""


def aliases_of(name: str) -> list[str]:
    """The earlier names of command ``name`` (:data:`ALIASES`)."""
    return [alias for alias, command in ALIASES.items() if command == name]
