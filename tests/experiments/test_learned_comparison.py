"""selfex compare-learned: its settings, its refusals before any run, the arm's spread and the paired
differences by hand, and a tiny comparison end to end that resumes from its run files."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from selfex_marl.agents.learned import Policy, save_policy
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.learned import comparison
from selfex_marl.experiments.common.obstacles import small_arena
from selfex_marl.experiments.common.run_store import RunSpec, load_record, play_run, run_path
from selfex_marl.experiments.learned.comparison import Arm, Group, LoadedPolicy, Settings, arm_row, paired, summarise
from selfex_marl.runtime import pre_experiment
from tests.cli.conftest import refused
from tests.conftest import ROOT

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
TINY = ("--seeds", "0,1", "--intervals", "2", "--budget-intervals", "3")


def tiny_policy(path: Path, width: int, seed: int, *, draw: int | None = None, history: bool = True) -> Path:
    """A random policy of 2 hidden units (weights drawn from ``draw``), saved as selfex train saves one
    (its meta as train writes it, training seed ``seed``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(100 * width + seed if draw is None else draw)
    policy = Policy.from_flat(rng.normal(0.0, 1.0, Policy.size(2, width)), 2, width, 1.0)
    rows = [{"generation": g, "best_score": 0.1 * g, "mean_score": 0.05 * g, "best_so_far": 0.1 * g} for g in (1, 2)]
    meta = {"settings": {"seed": seed, "width": width, "hidden": 2, "episodes": 1, "intervals": 2,
                         "objective": "net_travel", "energy_budget": 1.0, "sigma": 0.15, "start_noise": 1.0},
            "generations": 2, "objective": {"population": 4}, "episodes_run": 8, "training_seeds": [1000],
            **({"history": rows} if history else {})}
    save_policy(path, policy, meta)
    return path


@pytest.fixture
def policies(tmp_path) -> Path:
    """Two arms of two training seeds each, as scripts/train-learned lays them out."""
    for width in (2, 0):
        for seed in (0, 1):
            tiny_policy(tmp_path / "trained" / f"width{width}-seed{seed}" / "policy.npz", width, seed)
    return tmp_path / "trained"


@pytest.fixture
def nothing_runs(monkeypatch):
    """Fails the test if SelfEx's pre-experiment or any run starts."""
    def refuse(*args, **kwargs):
        raise AssertionError("work started before the refusal")
    monkeypatch.setattr(pre_experiment, "record_patterns", refuse)
    monkeypatch.setattr(comparison, "run_all", refuse)


def one_arm(name: str = "a", *files: str) -> tuple[Arm, ...]:
    return (Arm(name, tuple(Path(f) for f in files or ("p.npz",))),)


@pytest.mark.parametrize(("values", "option"), [
    ({"arm": ()}, "--arm: give at least one arm"),
    ({"arm": (Arm("a", (Path("p.npz"),)), Arm("a", (Path("q.npz"),)))}, "arm names must be distinct"),
    ({"arm": (Arm("a", (Path("p.npz"),)), Arm("b", (Path("p.npz"),)))}, "a policy file is in two arms"),
    ({"seeds": ()}, "--seeds"), ({"seeds": (1, 1)}, "--seeds"), ({"seeds": (-1,)}, "--seeds"),
    ({"intervals": 0}, "--intervals"), ({"budget_intervals": 0}, "--budget-intervals"),
    ({"energy_limit": math.nan}, "--energy-limit"), ({"energy_limit": 0.0}, "--energy-limit"),
    ({"lengths": (1,)}, "--lengths"), ({"lengths": (5, 5)}, "--lengths"), ({"lengths": (101,)}, "--lengths"),
    ({"oscillator": " "}, "--oscillator"), ({"start_noise": 2.0}, "--start-noise"),
    ({"robustness": ("bogus",)}, "--robustness"), ({"robustness": ("fault", "fault")}, "--robustness"),
    ({"fault_unit": -1}, "--fault-unit"), ({"fault_interval": -1}, "--fault-interval"),
    ({"fault_interval": 50}, "--fault-interval 50 is not inside a run of --intervals 50"),
    ({"perturbation_probability": 0.0}, "--perturbation-probability"),
    ({"perturbation_probability": 1.5}, "--perturbation-probability"),
    ({"perturbation_strength": 0.0}, "--perturbation-strength"),
    ({"perturbation_strength": math.inf}, "--perturbation-strength"),
    ({"small_arena": 0.0}, "--small-arena"), ({"small_arena": math.nan}, "--small-arena"),
])
def test_settings_refuse_a_bad_value_naming_its_option(values, option):
    with pytest.raises(ValueError, match=option.replace("[", r"\[")):
        Settings(**{"arm": one_arm(), **values})


def test_an_arm_is_a_word_and_files():
    for bad, message in (("a b", "is a word"), ("1a", "is a word"), ("a-b", "is a word")):
        with pytest.raises(ValueError, match=message):
            Arm(bad, (Path("p.npz"),))
    with pytest.raises(ValueError, match="no policy file"):
        Arm("a", ())
    with pytest.raises(ValueError, match="given twice"):
        Arm("a", (Path("p.npz"), Path("p.npz")))
    assert Settings(arm=one_arm()).lengths == (5, 10, 20, 40, 80) and Settings(arm=one_arm()).seeds == tuple(range(20))


@pytest.mark.parametrize(("argv", "message"), [
    (("--arm", "nofiles"), "argument --arm: expected NAME=FILE[,FILE...], got 'nofiles'"),
    (("--arm", "a b=p.npz"), "argument --arm: an arm's name is a word"),
    (("--arm", "a=nowhere/*.npz"), "argument --arm: 'nowhere/*.npz' matches no file"),
    (("--arm", "a=p.npz", "--seeds", "3,3"), "argument --seeds: seeds must be distinct ints >= 0"),
    (("--arm", "a=p.npz", "--intervals", "0"), "argument --intervals: must be an int >= 1, got 0"),
    (("--arm", "a=p.npz", "--budget-intervals", "0"), "argument --budget-intervals: must be an int >= 1, got 0"),
    (("--arm", "a=p.npz", "--energy-limit", "-1"), "argument --energy-limit: must be a finite number > 0"),
    (("--arm", "a=p.npz", "--lengths", "1,5"), "argument --lengths: must be distinct ints in 2..100"),
    (("--arm", "a=p.npz", "--lengths", "five"), "argument --lengths: expected cube counts like 5,10,20 or none"),
    (("--arm", "a=p.npz", "--start-noise", "3"), "argument --start-noise: must be a number in [0, 1], got 3.0"),
    (("--arm", "a=p.npz", "--arm", "a=q.npz"), "--arm: arm names must be distinct, got ['a', 'a']"),
    (("--arm", "a=p.npz", "--robustness", "fault,nap"), "argument --robustness: must be distinct conditions of "
                                                          "fault, perturbed, walls, or none"),
    (("--arm", "a=p.npz", "--fault-unit", "-1"), "argument --fault-unit: must be an int >= 0, got -1"),
    (("--arm", "a=p.npz", "--perturbation-probability", "0"), "argument --perturbation-probability: must be a "
                                                               "number in (0, 1]"),
    (("--arm", "a=p.npz", "--small-arena", "wide"), "argument --small-arena: expected a side in cube edges"),
    (("--arm", "a=p.npz", "--intervals", "5"), "--fault-interval 10 is not inside a run of --intervals 5 (0..4)"),
])
def test_the_command_refuses_a_bad_option_naming_it(tmp_path, capsys, nothing_runs, argv, message):
    assert message in refused(capsys, "--physics", "n_units=3", "compare-learned", *argv, "--out", str(tmp_path / "o"))
    assert not (tmp_path / "o").exists()


def test_a_missing_or_unreadable_policy_is_refused_before_any_run(tmp_path, capsys, nothing_runs, policies):
    good = str(policies / "width2-seed0" / "policy.npz")
    garbled = tmp_path / "garbled.npz"
    garbled.write_bytes(b"PK\x03\x04 not a policy")
    for bad in (tmp_path / "missing.npz", garbled, tmp_path):
        line = refused(capsys, "--physics", "n_units=3", "compare-learned", "--arm", f"a={good},{bad}",
                       "--oscillator", "none", "--out", str(tmp_path / "o"))
        assert line.startswith(f"selfex compare-learned: error: --arm a: policy {str(bad)!r} cannot be read"), line
    assert not (tmp_path / "o").exists()


def test_a_test_seed_that_trained_the_policy_is_refused(tmp_path, capsys, nothing_runs, policies):
    line = refused(capsys, "--physics", "n_units=3", "compare-learned", "--arm",
                   f"a={policies / 'width2-seed0' / 'policy.npz'}", "--seeds", "999-1000", "--oscillator", "none",
                   "--out", str(tmp_path / "o"))
    assert "--seeds [1000] are training seeds of --arm a" in line and "never saw" in line


def test_an_oscillator_that_cannot_be_imported_is_refused_saying_how(tmp_path, capsys, monkeypatch, nothing_runs,
                                                                    policies):
    monkeypatch.setitem(sys.modules, "phase_oscillator", None)  # not importable, whatever sys.path holds
    line = refused(capsys, "--physics", "n_units=3", "compare-learned", "--arm",
                   f"a={policies / 'width2-seed0' / 'policy.npz'}", "--out", str(tmp_path / "o"))
    assert "--oscillator phase_oscillator:make_agents" in line and "PYTHONPATH=examples/phase_oscillator" in line
    assert "--oscillator none" in line
    assert not (tmp_path / "o").exists()


def test_a_fixed_mix_of_another_creature_is_refused(tmp_path, capsys, nothing_runs, policies):
    line = refused(capsys, "--physics", "n_units=3", "compare-learned", "--arm",
                   f"a={policies / 'width2-seed0' / 'policy.npz'}", "--oscillator", "none", "--fixed-mix",
                   str(ROOT / "docs" / "results" / "upper_bound.json"), "--out", str(tmp_path / "o"))
    assert "--fixed-mix" in line and "upper_bound.json" in line and "best assignment must be null or 3 names" in line


# --- the summaries by hand --------------------------------------------------------------------------------


def runs_of(**columns: list[float]) -> list[dict]:
    """Runs on starts 0, 1, ... with the given measures (EnC_tot 10 where not given)."""
    n = len(next(iter(columns.values())))
    return [{"seed": s, "failed": False, "energy": columns.get("energy", [10.0] * n)[s],
             "avg_delta_s": columns.get("avg_delta_s", columns.get("net_travel"))[s],
             "net_travel": columns.get("net_travel")[s]} for s in range(n)]


def test_an_arm_is_the_mean_of_its_policies_with_their_spread_by_hand():
    # two training seeds, each the same on both starts: net travel 0.1 and 0.3; their mean 0.2, sd √2·0.1;
    # a resample draws both policies 0.1 (1/4), both 0.3 (1/4) or one of each: the interval [0.1, 0.3]
    arm = arm_row([runs_of(net_travel=[0.1, 0.1]), runs_of(net_travel=[0.3, 0.3])])
    travel = arm["net_travel"]
    assert travel["mean"] == pytest.approx(0.2) and travel["policy_means"] == pytest.approx([0.1, 0.3])
    assert travel["sd"] == pytest.approx(math.sqrt(2) * 0.1)
    assert (travel["low"], travel["high"]) == pytest.approx((0.1, 0.3)) and travel["starts"] == 2
    assert arm["energy"] == {"mean": 10.0, "low": 10.0, "high": 10.0, "starts": 2, "policy_means": [10.0, 10.0],
                             "sd": 0.0}
    # a failed start is left out of the arm, for every policy
    broken = runs_of(net_travel=[0.1, 0.5])
    broken[1]["net_travel"] = None
    assert arm_row([broken, runs_of(net_travel=[0.3, 0.9])])["net_travel"]["mean"] == pytest.approx(0.2)


def test_a_paired_difference_by_hand():
    # 0.3 and 0.5 against 0.1 and 0.4: differences 0.2 and 0.1, mean 0.15, interval [0.1, 0.2]
    d = paired(runs_of(net_travel=[0.3, 0.5]), runs_of(net_travel=[0.1, 0.4]))["net_travel"]
    assert (d["mean"], d["low"], d["high"], d["starts"]) == pytest.approx((0.15, 0.1, 0.2, 2))


def _loaded(arm: str, label: str, width: int, **training) -> LoadedPolicy:
    return LoadedPolicy(arm, f"{arm} seed {label}", f"{arm}-train{label}", Path("p.npz"), width, {}, training)


def test_the_arms_trainings_are_compared_field_by_field():
    alike = {"generations": 100, "population": 18, "episodes_run": 5400}
    same = comparison.fairness([_loaded("talk", "0", 4, **alike), _loaded("quiet", "0", 0, **alike)])
    assert same == {"same_training": True, "differs_in": {}}
    # CMA-ES's own population for 71 weights is 16, for 143 it is 18: without --popsize the silent arm runs fewer
    other = comparison.fairness([_loaded("talk", "0", 4, **alike), _loaded("talk", "1", 4, **alike),
                                 _loaded("quiet", "0", 0, **{**alike, "population": 16, "episodes_run": 4800})])
    assert other == {"same_training": False, "differs_in": {"population": {"talk": [18], "quiet": [16]},
                                                            "episodes_run": {"talk": [5400], "quiet": [4800]}}}


def test_the_summaries_of_each_item_by_hand():
    talk = [_loaded("talk", "0", 4), _loaded("talk", "1", 4)]
    quiet = [_loaded("quiet", "0", 0)]
    settings = Settings(arm=(Arm("talk", (Path("a"), Path("b"))), Arm("quiet", (Path("c"),))), seeds=(0, 1),
                        lengths=(), oscillator=None, budget_intervals=3, intervals=2, robustness=())
    T = 2
    runs = {Group("talk-train0", 3, T): runs_of(net_travel=[0.4, 0.6]),
            Group("talk-train1", 3, T): runs_of(net_travel=[0.6, 0.8]),
            Group("talk-train0-muted", 3, T): runs_of(net_travel=[0.1, 0.1]),
            Group("talk-train1-muted", 3, T): runs_of(net_travel=[0.1, 0.1]),
            Group("quiet-train0", 3, T): runs_of(net_travel=[0.3, 0.5]),
            Group("SelfEx", 3, T): runs_of(net_travel=[0.2, 0.4], energy=[12.0, 14.0]),
            **{Group(name, 3, 3): runs_of(net_travel=[0.5, 0.5], energy=[3.0, 3.05])
               for name in ("talk-train0", "talk-train1", "quiet-train0")}}
    summary = summarise(runs, [*talk, *quiet], settings, 3)
    ablation = summary["ablation"]
    assert ablation["arms"]["talk"]["net_travel"]["mean"] == pytest.approx(0.6)
    assert ablation["arms"]["talk"]["net_travel"]["policy_means"] == pytest.approx([0.5, 0.7])
    (difference,) = ablation["differences"]  # talk − quiet: 0.6 − 0.4
    assert (difference["a"], difference["b"]) == ("talk", "quiet")
    assert difference["net_travel"]["mean"] == pytest.approx(0.2)
    # each policy − itself muted, paired: 0.3 and 0.5 for seed 0 (mean 0.4), 0.5 and 0.7 for seed 1
    assert ablation["minus_muted"]["policies"]["talk seed 0"]["net_travel"]["mean"] == pytest.approx(0.4)
    assert ablation["minus_muted"]["arms"]["talk"]["net_travel"]["mean"] == pytest.approx(0.5)
    assert "quiet" not in ablation["arms_muted"] and "quiet seed 0" not in ablation["muted"]
    comparison_ = summary["comparison"]
    assert list(comparison_["comparators"]) == ["SelfEx"]
    # quiet − SelfEx on the same starts: 0.1 on each, a point
    assert comparison_["arm_minus"]["quiet"]["SelfEx"]["net_travel"] == pytest.approx(
        {"mean": 0.1, "low": 0.1, "high": 0.1, "starts": 2})
    assert comparison_["policy_minus"]["talk seed 1"]["SelfEx"]["energy"]["mean"] == pytest.approx(-3.0)
    budget = summary["budget"]
    assert budget["limit"] == pytest.approx(3.06)
    assert budget["horizons"]["2"]["holds"] is False  # EnC_tot 10 on 3 cubes
    assert budget["horizons"]["3"]["holds"] is True
    assert budget["horizons"]["3"]["policies"]["talk seed 0"]["energy_max"] == pytest.approx(3.05)
    assert summary["robustness"] == {}


def test_the_robustness_summaries_by_hand():
    talk = [_loaded("talk", "0", 0), _loaded("talk", "1", 0)]  # silent: no muted rows
    settings = Settings(arm=(Arm("talk", (Path("a"), Path("b"))),), seeds=(0, 1), lengths=(), oscillator=None,
                        budget_intervals=2, intervals=2, robustness=("fault", "walls"), fault_interval=1)
    T = 2
    runs = {Group("talk-train0", 3, T): runs_of(net_travel=[0.4, 0.6]),
            Group("talk-train1", 3, T): runs_of(net_travel=[0.6, 0.8]),
            Group("SelfEx", 3, T): runs_of(net_travel=[0.2, 0.4]),
            # the lost neighbour: 0.1 and 0.2 less for seed 0, 0.3 less on both starts for seed 1
            Group("talk-train0-fault", 3, T): [r | {"killed": ["unit_1"]} for r in runs_of(net_travel=[0.3, 0.4])],
            Group("talk-train1-fault", 3, T): [r | {"killed": ["unit_1"]} for r in runs_of(net_travel=[0.3, 0.5])],
            Group("SelfEx-fault", 3, T): [r | {"killed": k} for r, k in zip(runs_of(net_travel=[0.2, 0.1]),
                                                                         (["unit_1"], []))],
            # the small arena: at a wall half the intervals of seed 0's runs, none of seed 1's
            **{Group(f"{row}-walls", 3, T): [r | {"at_wall": w} for r, w in zip(runs_of(net_travel=[0.4, 0.6]),
                                                                                 (0.5, 0.0))]
               for row in ("talk-train0", "talk-train1", "SelfEx")}}
    robustness = summarise(runs, talk, settings, 3, arena=15.6)["robustness"]
    assert list(robustness) == ["fault", "walls"]
    fault, walls = robustness["fault"], robustness["walls"]
    assert fault["fault"] == "kill:unit_4@1" and fault["transport"] == "tcp" and walls["arena_size"] == 15.6
    seed0 = fault["policies"]["talk seed 0"]["minus_undisturbed"]["net_travel"]  # −0.1 and −0.2, paired
    assert (seed0["mean"], seed0["low"], seed0["high"]) == pytest.approx((-0.15, -0.2, -0.1))
    assert fault["policies"]["talk seed 1"]["minus_undisturbed"]["net_travel"]["mean"] == pytest.approx(-0.3)
    assert fault["arms"]["talk"]["minus_undisturbed"]["net_travel"]["mean"] == pytest.approx(-0.225)
    assert fault["arms"]["talk"]["net_travel"]["mean"] == pytest.approx(0.375)
    assert fault["selfex"]["minus_undisturbed"]["net_travel"]["mean"] == pytest.approx(-0.15)
    assert (fault["policies"]["talk seed 0"]["faulted"], fault["selfex"]["faulted"]) == (2, 1)
    assert walls["policies"]["talk seed 0"]["minus_undisturbed"]["net_travel"]["mean"] == pytest.approx(0.0)
    assert walls["selfex"]["at_wall"] == pytest.approx({"mean": 0.25, "low": 0.0, "high": 0.5, "starts": 2})
    assert walls["arms"]["talk"]["at_wall"]["mean"] == pytest.approx(0.25)
    assert "at_wall" not in fault["selfex"] and "faulted" not in walls["selfex"]


def test_the_small_arena_is_the_walls_studys():
    assert small_arena(CreatureConfig()) == 24.0  # docs/selfex.md: selfex --physics arena_size=24 walls
    assert small_arena(CreatureConfig(n_units=3)) == pytest.approx(15.6)  # the walls 6 edges from the chain's ends
    settings = Settings(arm=one_arm())
    assert settings.condition_physics(CreatureConfig(), "walls").arena_side == 24.0
    assert settings.condition_physics(CreatureConfig(), "perturbed").perturbation_probability == 0.1
    assert settings.condition_physics(CreatureConfig(), "fault") == CreatureConfig()
    assert settings.fault() == "kill:unit_4@10"


@pytest.mark.parametrize(("argv", "message"), [
    (("--seeds", "0,1", "--intervals", "20"), "--fault-unit 4: the creature has 3 cubes, unit_0..unit_2"),
    (("--seeds", "0,1", "--intervals", "20", "--fault-unit", "1", "--small-arena", "4"), "--small-arena 4: "),
])
def test_robustness_settings_that_do_not_fit_the_creature_are_refused(tmp_path, capsys, nothing_runs, policies,
                                                                       argv, message):
    line = refused(capsys, "--physics", "n_units=3", "compare-learned", "--arm",
                   f"a={policies / 'width2-seed0' / 'policy.npz'}", "--oscillator", "none", *argv,
                   "--out", str(tmp_path / "o"))
    assert message in line, line
    assert not (tmp_path / "o").exists()
    # left out, they are not checked
    assert comparison.check_inputs(CreatureConfig(n_units=3), Settings(
        arm=(Arm("a", (policies / "width2-seed0" / "policy.npz",)),), oscillator=None, robustness=("perturbed",)))


def test_a_fault_run_is_keyed_apart_and_never_reused_as_a_plain_run(tmp_path, monkeypatch, policies):
    """A cached plain run is not reused for the fault's run of the same policy, start and creature."""
    physics = CreatureConfig(n_units=3)
    settings = Settings(arm=(Arm("a", (policies / "width2-seed0" / "policy.npz",)),), seeds=(0, 1), intervals=2,
                        budget_intervals=2, lengths=(), oscillator=None, robustness=("fault",), fault_unit=1,
                        fault_interval=1)
    loaded = comparison.check_inputs(physics, settings)
    groups = comparison.plan(physics, comparison.SelfExConfig(), settings, loaded,
                             {("SelfEx", 3): "k", ("SelfEx-fault", 3): "k"}, "code")
    plain, fault = groups[Group("a-train0", 3, 2)], groups[Group("a-train0-fault", 3, 2)]
    for p, f in zip(plain, fault):
        assert f.faults == ("kill:unit_1@1",) and p.faults == ()
        assert f.describe()["faults"] == ["kill:unit_1@1"] and f.describe()["transport"] == "tcp"
        assert "faults" not in p.describe() and f.key != p.key and f.code != p.code  # the tcp code in its key
        assert (f.seed, f.physics, f.policy) == (p.seed, p.physics, p.policy)
    runs = tmp_path / "runs"
    runs.mkdir()
    for spec in plain:  # the plain runs on disk, and a copy of each where the fault's would be
        record = play_run(spec, None)
        run_path(runs, spec).write_text(json.dumps(record))
        run_path(runs, same_seed(spec, fault)).write_text(json.dumps(record))
    assert all(load_record(run_path(runs, f), f.key) is None for f in fault)
    submitted = []

    def capture(todo, *args, **kwargs):
        submitted.extend(spec for spec, _ in todo)
        raise KeyboardInterrupt

    monkeypatch.setattr(comparison, "run_all", capture)
    with pytest.raises(KeyboardInterrupt):
        comparison.measure(SimpleNamespace(describe=lambda: "nowhere"), {g: groups[g] for g in (Group("a-train0", 3, 2), Group("a-train0-fault", 3, 2))},
                           runs, None)
    assert submitted == fault  # the plain runs reused, the fault's run


def same_seed(plain: RunSpec, fault: list[RunSpec]) -> RunSpec:
    """The fault's spec of the same seed as ``plain``."""
    return next(f for f in fault if f.seed == plain.seed)


# --- end to end ---------------------------------------------------------------------------------------------


def run_command(tmp_path: Path, policies: Path, *extra: str) -> subprocess.CompletedProcess:
    """The tiny comparison, its robustness section left out (``--robustness none``)."""
    env = {**os.environ, "SELFEX_CACHE_DIR": str(tmp_path / "cache"),
           "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "examples" / "phase_oscillator")])}
    command = [sys.executable, "-m", "selfex_marl.cli", "--physics", "n_units=3", "compare-learned",
               "--arm", f"talk={policies}/width2-seed*/policy.npz", "--arm", f"quiet={policies}/width0-seed*/policy.npz",
               *TINY, "--lengths", "3,4", "--workers", "2", "--out", str(tmp_path / "out"), "--robustness", "none",
               *extra]
    return subprocess.run(command, capture_output=True, text=True, timeout=600, env=env, cwd=tmp_path)


def test_a_tiny_comparison_writes_its_files_and_resumes(tmp_path, policies):
    best = tmp_path / "best.json"
    best.write_text(json.dumps({"selfex": {"k_p": 2.0}}))
    mix = tmp_path / "fixed_mix.json"
    mix.write_text(json.dumps({"best": {"energy": 1.8, "avg_delta_s": 0.0, "assignment": None,
                                        "forces": [[[0.3, 0.0, 0.0], [-0.3, 0.0, 0.0]]] * 3}}))
    (policies / "width0-seed1" / "training.json").write_text("{}")  # its own meta's curve is drawn, not this
    first = run_command(tmp_path, policies, "--best", str(best), "--fixed-mix", str(mix))
    assert first.returncode == 0, first.stderr
    out = tmp_path / "out"
    result = json.loads((out / "comparison.json").read_text())
    # at 3 cubes: 4 policies, 2 muted, SelfEx, its best, the fixed mix, 5 patterns, the oscillator (15 rows);
    # the budget's 4; at 4 cubes 4 policies, SelfEx and the oscillator; 3 cubes is the creature's, run once
    assert result["runs_computed"] == 2 * (15 + 4 + 6) and result["runs_reused"] == 0
    assert len(list((out / "runs").glob("*.json"))) == 50
    assert [p["label"] for p in result["policies"]] == ["talk seed 0", "talk seed 1", "quiet seed 0", "quiet seed 1"]
    assert result["fairness"] == {"same_training": True, "differs_in": {}}
    assert list(result["comparison"]["comparators"]) == ["SelfEx", "SelfEx-best", "fixed-mix", "Type1", "Type2",
                                                         "Type3", "Type4", "Type5", "oscillator"]
    assert set(result["ablation"]["muted"]) == {"talk seed 0", "talk seed 1"}
    assert [(d["a"], d["b"]) for d in result["ablation"]["differences"]] == [("talk", "quiet")]
    assert result["budget"]["horizons"]["3"]["holds"] is True  # within 1 per cube by construction
    assert list(result["lengths"]) == ["3", "4"]
    assert set(result["lengths"]["4"]["rows"]) == {"talk seed 0", "talk seed 1", "quiet seed 0", "quiet seed 1",
                                                   "SelfEx", "phase oscillator"}
    every = {(r["row"], r["n_units"], r["intervals"]): [run["seed"] for run in r["runs"]] for r in result["runs"]}
    assert all(seeds == [0, 1] for seeds in every.values()) and len(every) == 25
    assert result["provenance"]["command"][:4] == ["selfex", "--physics", "n_units=3", "compare-learned"]
    text = (out / "comparison.md").read_text()
    for heading in ("## The policies", "## What talking is worth", "## Against every other controller",
                    "### talk − each comparator", "## The energy budget", "## One policy for any length"):
        assert heading in text
    assert "## Robustness" not in text and result["robustness"] == {} and result["settings"]["robustness"] == []
    assert "not run (--robustness none)" in text
    assert "| talk − quiet |" in text and "| talk − talk muted |" in text and "| best fixed mix found |" in text
    assert (out / "training.png").read_bytes()[:8] == PNG_MAGIC
    assert "width0-seed1/policy.npz (its meta)" in text

    # the same command again: every run reused, the same summaries
    again = run_command(tmp_path, policies, "--best", str(best), "--fixed-mix", str(mix))
    assert again.returncode == 0, again.stderr
    resumed = json.loads((out / "comparison.json").read_text())
    assert (resumed["runs_computed"], resumed["runs_reused"]) == (0, 50)
    for section in ("ablation", "comparison", "budget", "lengths", "runs"):
        assert resumed[section] == result[section]

    # a policy retrained under the same path: its runs (and only those) again; a lost run file: it alone
    tiny_policy(policies / "width0-seed1" / "policy.npz", 0, 1, draw=12345)
    next(iter(sorted((out / "runs").glob("Type1-n3-*.json")))).unlink()
    third = run_command(tmp_path, policies, "--best", str(best), "--fixed-mix", str(mix))
    assert third.returncode == 0, third.stderr
    retrained = json.loads((out / "comparison.json").read_text())
    assert retrained["runs_computed"] == 2 * 3 + 1  # its 3 groups (3 cubes, the budget, 4 cubes) and the lost run
    assert retrained["ablation"]["policies"]["quiet seed 1"] != result["ablation"]["policies"]["quiet seed 1"]
    assert retrained["ablation"]["policies"]["quiet seed 0"] == result["ablation"]["policies"]["quiet seed 0"]


def test_a_tiny_comparison_with_its_robustness_section(tmp_path, policies):
    """One arm of two policies and SelfEx, each with a lost neighbour over tcp, perturbations on and the small
    arena, into comparison.json and comparison.md; the same command again reuses every run."""
    env = {**os.environ, "SELFEX_CACHE_DIR": str(tmp_path / "cache"), "PYTHONPATH": str(ROOT)}
    command = [sys.executable, "-m", "selfex_marl.cli", "--physics", "n_units=3", "compare-learned",
               "--arm", f"talk={policies}/width2-seed*/policy.npz", "--seeds", "0,1", "--intervals", "3",
               "--budget-intervals", "3", "--lengths", "none", "--oscillator", "none", "--fault-unit", "1",
               "--fault-interval", "1", "--perturbation-probability", "0.5", "--workers", "2",
               "--out", str(tmp_path / "out")]
    first = subprocess.run(command, capture_output=True, text=True, timeout=600, env=env, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    out = tmp_path / "out"
    result = json.loads((out / "comparison.json").read_text())
    # 2 policies, 2 muted, SelfEx, 5 patterns (10 rows; the budget's horizon is the same); 3 conditions of 3 rows
    assert result["runs_computed"] == 2 * (10 + 3 * 3)
    robustness = result["robustness"]
    assert list(robustness) == ["fault", "perturbed", "walls"]
    assert result["settings"]["robustness"] == ["fault", "perturbed", "walls"]
    fault = robustness["fault"]
    assert fault["fault"] == "kill:unit_1@1" and set(fault["policies"]) == {"talk seed 0", "talk seed 1"}
    assert all(row["faulted"] == 2 for row in (*fault["policies"].values(), fault["selfex"]))
    # the killed unit spends nothing from interval 1 on: less energy than undisturbed on every start
    assert fault["selfex"]["minus_undisturbed"]["energy"]["high"] < 0
    assert fault["arms"]["talk"]["minus_undisturbed"]["energy"]["high"] < 0
    assert robustness["perturbed"]["perturbation_probability"] == 0.5
    assert robustness["walls"]["arena_size"] == pytest.approx(15.6)
    for condition in robustness.values():
        for row in (*condition["policies"].values(), condition["selfex"], *condition["arms"].values()):
            assert {"energy", "avg_delta_s", "net_travel"} <= set(row["minus_undisturbed"])
            assert row["net_travel"]["starts"] == 2
    assert 0 <= robustness["walls"]["selfex"]["at_wall"]["mean"] <= 1
    files = {r["row"]: r["runs"] for r in result["runs"]}
    assert all(run["killed"] == ["unit_1"] for run in files["talk-train0-fault"])
    faulted = [json.loads((out / "runs" / run["file"]).read_text())["spec"] for run in files["SelfEx-fault"]]
    assert all(spec["faults"] == ["kill:unit_1@1"] and spec["transport"] == "tcp" for spec in faulted)
    text = (out / "comparison.md").read_text()
    for heading in ("## Robustness (3 cubes, 3 intervals)", "### A lost neighbour: kill:unit_1@1 over tcp",
                    "### Perturbations on: probability 0.5", "### The small arena: 15.6 edges a side"):
        assert heading in text
    assert "| Δ net travel | faulted |" in text and "| Δ net travel | at wall, % |" in text

    again = subprocess.run(command, capture_output=True, text=True, timeout=600, env=env, cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    resumed = json.loads((out / "comparison.json").read_text())
    assert (resumed["runs_computed"], resumed["runs_reused"]) == (0, 2 * 19)
    assert resumed["robustness"] == robustness
