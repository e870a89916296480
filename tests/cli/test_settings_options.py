"""Options made from a settings dataclass: help from the field's docstring, default from the field,
the value checked by the dataclass."""

from __future__ import annotations

import argparse

import pytest

from selfex_marl.cli.arguments import seed_list, seed_text
from selfex_marl.cli.settings import Reads, add_settings, help_of, settings_from
from selfex_marl.experiments.walls.study import Settings


def parser() -> argparse.ArgumentParser:
    made = argparse.ArgumentParser(exit_on_error=False)
    add_settings(made, Settings, {"seeds": Reads(seed_list, seed_text), "intervals": Reads(int)})
    return made


def test_an_option_has_its_fields_docstring_and_default():
    (seeds, intervals) = [a for a in parser()._actions if a.dest in ("seeds", "intervals")]
    assert (seeds.help, seeds.default) == ("seeds", "10-19")
    assert (intervals.help, intervals.default) == ("intervals per run", "190")
    assert settings_from(Settings, parser().parse_args([])) == Settings()


def test_a_value_is_checked_by_the_dataclass():
    with pytest.raises(argparse.ArgumentError, match="argument --intervals: must be an int >= 1, got 0"):
        parser().parse_args(["--intervals", "0"])


@pytest.mark.parametrize("doc", ["avgΔS below which.", "SelfEx's seeds.\n\n    More."])
def test_help_keeps_a_word_with_capitals(doc):
    assert help_of(doc) == doc.split(".")[0]


@pytest.mark.parametrize("seeds", [(10, 11, 12), (0, 2, 3, 7), (5,)])
def test_seed_text_reads_back(seeds):
    assert seed_list(seed_text(seeds)) == seeds


def test_a_repeated_option_is_one_item_of_the_fields_tuple_each_time():
    from selfex_marl.experiments.walls.study import Settings as Walls

    made = argparse.ArgumentParser(exit_on_error=False)
    add_settings(made, Walls, {"seeds": Reads(int, repeat=True)})
    assert settings_from(Walls, made.parse_args(["--seeds", "3", "--seeds", "5"])).seeds == (3, 5)
    assert settings_from(Walls, made.parse_args([])) == Walls()  # none given: the field's default
    with pytest.raises(argparse.ArgumentError, match="argument --seeds: must be distinct ints >= 0, got \\(-1,\\)"):
        made.parse_args(["--seeds", "-1"])  # each item checked alone, as the tuple of it
