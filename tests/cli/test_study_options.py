"""selfex search, ensemble, fixed-mix, reproduce and train take their options from their studies' settings:
help from each field's docstring, default from the field, a bad value refused naming the option."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from selfex_marl.cli.main import build_parser
from selfex_marl.cli.settings import field_docs, help_of, option_help, settings_from
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.common.starts import StartNoise
from selfex_marl.experiments.ensemble import study as ensemble
from selfex_marl.experiments.fixed_mix import study as fixed_mix
from selfex_marl.experiments.learned import comparison, train
from selfex_marl.experiments.reproduce import study as reproduce
from selfex_marl.experiments.search import space as search
from tests.cli.conftest import refused

SMALL = ("--physics", "n_units=3")
REQUIRED = {"search": ("--trials", "1"), "compare-learned": ("--arm", "a=p.npz")}
"""What a command needs besides --out."""
STUDIES = {
    "search": (search.Settings, ("objective", "measure", "trials", "seeds", "holdout_seeds", "validation_seeds",
                                 "test_seeds", "finalists", "report_intervals", "start_noise", "intervals",
                                 "sampler_seed")),
    "ensemble": (ensemble.Settings, ("runs", "intervals", "start_noise", "best")),
    "fixed-mix": (fixed_mix.Settings, ("mode", "objective", "starts", "start_noise", "evaluations", "min_evaluations",
                                       "intervals", "seed")),
    "reproduce": (reproduce.Settings, ("runs", "start_noise", "best", "intervals", "long_intervals",
                                       "stuck_threshold")),
    "train": (train.TrainSettings, ("hidden", "width", "popsize", "episodes", "intervals", "sigma", "seed",
                                    "start_noise", "objective", "energy_budget")),
    "compare-learned": (comparison.Settings, ("arm", "seeds", "intervals", "budget_intervals", "energy_limit",
                                              "lengths", "start_noise", "best", "oscillator", "robustness",
                                              "fault_unit", "fault_interval", "perturbation_probability",
                                              "perturbation_strength", "small_arena")),
}
"""Each command, its study's settings and the fields that are its options."""
START_NOISE_HELP = ("the starts' jitter (CreatureConfig.reset_noise_scale): 1, the calibration's, each seed its own "
                    "start; 0, the paper's plain start for every seed")


def actions(command: str) -> dict[str, argparse.Action]:
    parser = build_parser(command)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[command]
    return {action.dest: action for action in sub._actions}


def parsed(command: str, *argv: str) -> argparse.Namespace:
    return build_parser(command).parse_args([command, *REQUIRED.get(command, ()), "--out", "o", *argv])


@pytest.mark.parametrize("command", list(STUDIES))
def test_each_option_has_its_fields_docstring_and_default(command):
    cls, names = STUDIES[command]
    found = actions(command)
    for name in names:
        assert found[name].option_strings == [f"--{name.replace('_', '-')}"]
        assert found[name].help == option_help(cls, name) and found[name].help
    required = {"search": {"trials": 1},
                "compare-learned": {"arm": (comparison.Arm("a", (Path("p.npz"),)),)}}.get(command, {})
    assert settings_from(cls, parsed(command)) == cls(**required)  # every default the field's


@pytest.mark.parametrize(("command", "name", "text"), [
    ("search", "finalists", "constrained: trials run on validation"),
    ("search", "seeds", "training seeds (pareto: 0,1,2; constrained: 100-104)"),
    ("search", "start_noise", f"{START_NOISE_HELP}; none given: pareto, --physics's; constrained, 1"),
    ("ensemble", "runs", "starts × seeds 0..RUNS-1 of every row"),
    ("ensemble", "start_noise", START_NOISE_HELP),
    ("fixed-mix", "seed", "seeds CMA-ES"),
    ("fixed-mix", "start_noise", START_NOISE_HELP),
    ("reproduce", "start_noise", START_NOISE_HELP),
])
def test_the_help_is_the_fields_docstring(command, name, text):
    assert " ".join(actions(command)[name].help.split()) == text  # as --help shows it, wrapped anew
    if name != "start_noise":
        assert help_of(field_docs(STUDIES[command][0])[name]) == text


def test_start_noise_is_one_option_written_once_in_start_noise():
    assert " ".join(help_of(field_docs(StartNoise)["start_noise"]).split()) == START_NOISE_HELP
    for command, (cls, _) in STUDIES.items():
        assert issubclass(cls, StartNoise) and ("start_noise" not in field_docs(cls)) == (command != "search")
        action = actions(command)["start_noise"]
        assert action.metavar == "SCALE" and " ".join(action.help.split()).startswith(START_NOISE_HELP)
    assert [actions(c)["start_noise"].default for c in STUDIES] == [None, "1.0", "1.0", "1.0", "1.0", "1.0"]


def test_search_needs_trials_and_lists_the_choices():
    found = actions("search")
    assert found["trials"].required and found["trials"].default is None
    assert found["objective"].choices == search.OBJECTIVES and found["measure"].choices == search.MEASURES
    assert actions("fixed-mix")["mode"].choices == fixed_mix.MODES


def test_compare_learned_needs_an_arm_and_takes_one_per_option():
    found = actions("compare-learned")
    assert found["arm"].required and found["arm"].default == [] and found["arm"].metavar == "NAME=FILES"
    args = parsed("compare-learned", "--arm", "b=q.npz,r.npz", "--lengths", "none", "--oscillator", "none")
    settings = settings_from(comparison.Settings, args)
    assert [arm.text() for arm in settings.arms] == ["a=p.npz", "b=q.npz,r.npz"]
    assert settings.lengths == () and settings.oscillator is None
    assert settings.robustness == ("fault", "perturbed", "walls") and settings.small_arena is None
    args = parsed("compare-learned", "--robustness", "none", "--small-arena", "30")
    assert settings_from(comparison.Settings, args).robustness == () and args.small_arena == 30.0
    assert parsed("compare-learned", "--robustness", "walls,fault").robustness == ("walls", "fault")
    assert parsed("compare-learned", "--small-arena", "none").small_arena is None


@pytest.mark.parametrize(("argv", "message"), [
    (("search", "--trials", "0"), "argument --trials: must be an int >= 1, got 0"),
    (("search", "--trials", "1", "--finalists", "0"), "argument --finalists: must be an int >= 1, got 0"),
    (("search", "--trials", "1", "--report-intervals", "0"), "argument --report-intervals: must be an int >= 1"),
    (("search", "--trials", "1", "--objective", "both"), "argument --objective: must be one of"),
    (("search", "--trials", "1", "--start-noise", "nan"), "argument --start-noise: must be a number in [0, 1], got nan"),
    (("search", "--trials", "1", "--sampler-seed", "x"), "argument --sampler-seed: invalid int value: 'x'"),
    (("search", "--trials", "1", "--seeds", "0,1", "--holdout-seeds", "1-3"),
     "--holdout-seeds must not repeat training seeds: [1]"),
    (("search", "--trials", "1", "--objective", "constrained", "--test-seeds", "100"),
     "--seeds and --test-seeds must be apart, both have [100]"),
    (("ensemble", "--runs", "0"), "argument --runs: must be an int >= 1, got 0"),
    (("ensemble", "--intervals", "-1"), "argument --intervals: must be an int >= 1, got -1"),
    (("ensemble", "--start-noise", "-0.5"), "argument --start-noise: must be a number in [0, 1], got -0.5"),
    (("--physics", "reset_noise_scale=0.5", "ensemble"), "ensemble sets the starts with --start-noise"),
    (("fixed-mix", "--mode", "free"), "argument --mode: must be one of ('columns', 'forces'), got 'free'"),
    (("fixed-mix", "--seed", "-1"), "argument --seed: must be an int >= 0, got -1"),
    (("fixed-mix", "--evaluations", "0"), "argument --evaluations: must be an int >= 1, got 0"),
    (("fixed-mix", "--starts", "4,4"), "argument --starts: seeds must be distinct ints >= 0, got '4,4'"),
    (("fixed-mix", "--min-evaluations", "301"), "--min-evaluations (301) must be <= --evaluations (300)"),
    (("--physics", "reset_noise_scale=0.5", "fixed-mix"), "fixed-mix sets the starts with --start-noise"),
])
def test_a_bad_value_is_refused_naming_its_option(tmp_path, capsys, no_pre_experiment, argv, message):
    assert message in refused(capsys, *SMALL, *argv, "--out", str(tmp_path / "out"))
    assert not (tmp_path / "out").exists()


def test_fields_that_must_agree_are_checked_together_not_one_by_one():
    # each value alone would clash with the other field's default (training seeds 0,1,2; 300 evaluations)
    args = parsed("search", "--holdout-seeds", "0-5", "--seeds", "7,8")
    assert settings_from(search.Settings, args).holdout_seeds == (0, 1, 2, 3, 4, 5)
    args = parsed("fixed-mix", "--min-evaluations", "400", "--evaluations", "500")
    assert settings_from(fixed_mix.Settings, args).min_evaluations == 400
    args = parsed("search", "--objective", "constrained", "--test-seeds", "100-104", "--seeds", "0-4")
    assert settings_from(search.Settings, args).training_seeds == (0, 1, 2, 3, 4)


def test_each_study_starts_its_runs_at_its_start_noise():
    base = CreatureConfig(reset_noise_scale=0.25)
    assert search.Settings().on(base) == base  # pareto, none given: the physics' own
    assert search.Settings(objective="constrained").on(base).reset_noise_scale == 1.0
    assert search.Settings(start_noise=0.0).on(base).reset_noise_scale == 0.0
    assert fixed_mix.Settings().on(base).reset_noise_scale == reproduce.Settings().on(base).reset_noise_scale == 1.0
    assert ensemble.Settings(start_noise=0.5).on(base) == CreatureConfig(reset_noise_scale=0.5)
