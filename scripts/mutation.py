"""Runs mutmut on one module at a time with that module's own tests; prints scores and survivors.

Called by ``scripts/mutation`` (which installs mutmut 3.10 and runs this under ``nice``).
Each target is mutated in a fresh temporary copy of the project (``selfex_marl/``,
``tests/``, ``pyproject.toml``) holding a ``setup.cfg`` that names the module and its
tests, so nothing in the worktree changes. For the environment only the mutants of
``step`` and what it calls to check actions and report (``methods``) are run and counted:
the whole of creature.py against the env tests takes hours on two cores.

mutmut switches a mutant on inside a process that imported the module already, so a
mutant of code that runs at import time (the wire format's encoders and decoders, which
``schema.py`` compiles when the message types are declared) is never switched on and
would count as a survivor. A ``fresh`` target is therefore not run by mutmut at all:
mutmut only writes its mutants, and each one runs in its own process, forked from a server
that has imported pytest, numpy and hypothesis but nothing of the package, with the mutant
switched on before the first import of it. The child runs the target's tests in order and
stops at the first failure (``-x``, no traceback: pytest would parse the megabytes of the mutated source to show one), without the conftest files (the message tests need
none, and the root one imports MuJoCo); hypothesis is derandomised, so a run gives the same
statuses every time. ``MUTATION_JOBS`` children run at once (default 2);
``MUTATION_SAMPLE=N`` runs N mutants drawn with a fixed seed (0) instead of all, and
``MUTATION_ONLY=PATTERN,...`` those whose names match (a run's survivors, again).
"""

from __future__ import annotations

import fnmatch
import json
import os
import random
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MUTMUT = Path(sys.executable).parent / "mutmut"
TIMEOUT = int(os.environ.get("MUTATION_TIMEOUT", "1800"))
JOBS = int(os.environ.get("MUTATION_JOBS", "2"))
SAMPLE = int(os.environ.get("MUTATION_SAMPLE", "0"))
ONLY = [p for p in os.environ.get("MUTATION_ONLY", "").split(",") if p]
"""Fresh targets: only the mutants whose names match one of these ``fnmatch`` patterns (e.g. last run's survivors)."""
VERBOSE = bool(os.environ.get("MUTATION_VERBOSE"))
MUTANT_TIMEOUT = 120
"""Seconds one fresh mutant may run (an endless loop counts as a timeout)."""


@dataclass(frozen=True)
class Target:
    name: str
    module: str
    tests: tuple[str, ...]
    methods: tuple[str, ...] = ()
    """Only the mutants of these methods are run and counted (empty: the whole module)."""
    fresh: bool = False
    """Runs every mutant in its own fresh process (import-time code), not through mutmut's runner."""

    @property
    def patterns(self) -> list[str]:
        """mutmut's names of those mutants, as ``fnmatch`` patterns."""
        return [f"*ǁ{method}__mutmut_*" for method in self.methods]


WIRE_TESTS = ("tests/messaging/test_schema.py", "tests/messaging/test_messages.py",
              "tests/messaging/test_framing.py", "tests/messaging/test_bus.py",
              "tests/distributed/test_wire.py", "tests/messaging/test_decoder_properties.py",
              "tests/test_golden.py::test_the_wire_format_is_unchanged")
"""Every test that exercises schema.py or framing.py, the quick ones first (``-x`` stops at the first failure)."""

TARGETS = (
    Target("equations", "selfex_marl/agents/equations.py", ("tests/agents/test_equations.py",)),
    Target("messages", "selfex_marl/messaging/messages.py",
           ("tests/messaging/test_messages.py", "tests/messaging/test_decoder_properties.py")),
    Target("lymphnode", "selfex_marl/agents/lymphnode.py", ("tests/agents/test_lymphnode.py",)),
    Target("schema", "selfex_marl/messaging/schema.py", WIRE_TESTS, fresh=True),
    Target("framing", "selfex_marl/messaging/framing.py", WIRE_TESTS, fresh=True),
    Target("env step", "selfex_marl/envs/creature.py",
           ("tests/envs/test_creature_env.py", "tests/envs/test_action_properties.py"),
           methods=("step", "_validated_forces", "_rewards", "_infos", "_blow_up")),
)


def run(target: Target) -> None:
    with tempfile.TemporaryDirectory(prefix="selfex-mutation-") as tmp:
        work = Path(tmp)
        for entry in ("selfex_marl", "tests"):
            shutil.copytree(ROOT / entry, work / entry, ignore=shutil.ignore_patterns("__pycache__"))
        shutil.copy(ROOT / "pyproject.toml", work)
        (work / "setup.cfg").write_text(
            "[mutmut]\nsource_paths=selfex_marl\n"
            f"only_mutate={target.module}\n"
            "pytest_add_cli_args_test_selection=\n" + "".join(f"    {t}\n" for t in target.tests))
        env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
        started = time.monotonic()
        counted = run_fresh(target, work, env) if target.fresh else run_mutmut(target, work, env)
        if counted is None:
            return
        killed = sum(1 for s in counted.values() if s == "killed")
        survived = sorted(name for name, s in counted.items() if s == "survived")
        other = len(counted) - killed - len(survived)
        score = killed / max(1, killed + len(survived))
        print(f"{target.name} ({target.module}): {killed} killed, {len(survived)} survived, "
              f"{other} other (timeout/not checked): score {score:.0%} in {time.monotonic() - started:.0f} s",
              flush=True)
        for name in survived:
            diff = subprocess.run([str(MUTMUT), "show", name], cwd=work, env=env,
                                  capture_output=True, text=True).stdout
            changed = [line for line in diff.splitlines() if line[:1] in "+-" and line[:3] not in ("+++", "---")]
            print(f"  {name.split('.')[-1]}: " + " -> ".join(line[1:].strip() for line in changed))


def run_mutmut(target: Target, work: Path, env: dict[str, str]) -> dict[str, str]:
    """mutmut's own run (mutants switched on in a process that imported the module): each mutant's status."""
    try:
        subprocess.run([str(MUTMUT), "run", *target.patterns], cwd=work, env=env, timeout=TIMEOUT,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        print(f"{target.name}: stopped after {TIMEOUT} s (MUTATION_TIMEOUT); scores are partial")
    listing = subprocess.run([str(MUTMUT), "results", "--all", "true"], cwd=work, env=env,
                             capture_output=True, text=True).stdout
    statuses = dict(re.findall(r"^\s*(\S+): (\S.*)$", listing, flags=re.M))
    return {name: status for name, status in statuses.items()
            if not target.patterns or any(fnmatch.fnmatch(name, p) for p in target.patterns)}


GENERATE = """
from os import makedirs
from mutmut.__main__ import create_mutants, store_lines_covered_by_tests
from mutmut.configuration import config, get_mutants_dir
from mutmut.mutation.trampoline import set_mutant_under_test
from mutmut.utils.file_utils import copy_also_copy_files, copy_src_dir, setup_source_paths
set_mutant_under_test("mutant_generation")
config()
makedirs(get_mutants_dir(), exist_ok=True)
copy_src_dir(); copy_also_copy_files(); setup_source_paths(); store_lines_covered_by_tests()
create_mutants(2)
"""
"""mutmut's mutant generation alone (the first step of ``mutmut run``)."""

SERVE = r"""
import compileall, json, os, signal, sys, time
sys.path.insert(0, os.getcwd())
sys.dont_write_bytecode = False
compileall.compile_dir("selfex_marl", quiet=1)  # the mutated module is megabytes: compiled once, not per child
import importlib, numpy, pytest, hypothesis, hypothesis.strategies, _pytest.config  # the slow imports, once
for plugin in _pytest.config.default_plugins:  # pytest's own plugins; nothing of the package
    importlib.import_module(f"_pytest.{plugin}")
from mutmut.mutation.trampoline import set_mutant_under_test
hypothesis.settings.register_profile("mutation", derandomize=True, database=None)
hypothesis.settings.load_profile("mutation")
job = json.load(sys.stdin)
waiting, running = list(job["mutants"]), {}
while waiting or running:
    while waiting and len(running) < job["jobs"]:
        name = waiting.pop(0)
        pid = os.fork()
        if pid == 0:
            set_mutant_under_test(name)  # before the package's first import: its import-time code is mutated too
            quiet = os.open(os.devnull, os.O_WRONLY)
            os.dup2(quiet, 1)
            os.dup2(quiet, 2)
            try:
                code = pytest.main(["-x", "-q", "--tb=no", "-p", "no:cacheprovider", "--noconftest", *job["tests"]])
            except BaseException:
                code = 1
            os._exit(int(code))
        running[pid] = (name, time.monotonic())
    pid, status = os.waitpid(-1, os.WNOHANG)
    if pid == 0:
        for pid, (name, began) in list(running.items()):
            if time.monotonic() - began > job["timeout"]:
                os.kill(pid, signal.SIGKILL)
        time.sleep(0.02)
        continue
    name, began = running.pop(pid)
    code = os.waitstatus_to_exitcode(status)
    outcome = "survived" if code == 0 else "timeout" if code == -signal.SIGKILL else "killed"
    print(json.dumps([name, outcome, round(time.monotonic() - began, 2)]), flush=True)
"""
"""The fork server: reads {mutants, tests, jobs, timeout} on stdin, prints [name, status, seconds] per mutant."""


def run_fresh(target: Target, work: Path, env: dict[str, str]) -> dict[str, str] | None:
    """Every mutant (or a fixed-seed sample) in its own fresh process: each one's status, None if unusable."""
    subprocess.run([sys.executable, "-c", GENERATE], cwd=work, env=env, check=True,
                   stdout=subprocess.DEVNULL)
    meta = json.loads((work / "mutants" / f"{target.module}.meta").read_text())
    names = sorted(n for n in meta["exit_code_by_key"] if not ONLY or any(fnmatch.fnmatch(n, p) for p in ONLY))
    if SAMPLE and SAMPLE < len(names):
        print(f"{target.name}: {SAMPLE} of {len(names)} mutants, drawn with seed 0 (MUTATION_SAMPLE)")
        names = sorted(random.Random(0).sample(names, SAMPLE))
    deadline = time.monotonic() + TIMEOUT
    controls = fresh_statuses(work, env, ["", "fail"], target.tests, deadline)
    if controls != {"": "survived", "fail": "killed"}:
        print(f"{target.name}: the tests do not pass without a mutant, or do not fail with mutmut's failing "
              f"mutant, in a fresh process ({controls}); no mutant run")
        return None
    statuses = fresh_statuses(work, env, names, target.tests, deadline)
    if len(statuses) < len(names):
        print(f"{target.name}: stopped after {TIMEOUT} s (MUTATION_TIMEOUT); scores are partial")
    return {name: statuses.get(name, "not checked") for name in names}


def fresh_statuses(work: Path, env: dict[str, str], mutants: list[str], tests: tuple[str, ...],
                   deadline: float) -> dict[str, str]:
    """Runs ``tests`` against each mutant in a process forked before any import of the package."""
    job = {"mutants": mutants, "tests": list(tests), "jobs": JOBS, "timeout": MUTANT_TIMEOUT}
    server = subprocess.Popen([sys.executable, "-c", SERVE], cwd=work / "mutants", text=True,
                              env={**env, "MUTANT_UNDER_TEST": "", "OPENBLAS_NUM_THREADS": "1",
                                   "PYTEST_DISABLE_PLUGIN_AUTOLOAD": "1"},
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, start_new_session=True)
    server.stdin.write(json.dumps(job))
    server.stdin.close()
    statuses: dict[str, str] = {}
    try:
        for line in server.stdout:
            name, status, seconds = json.loads(line)
            if VERBOSE:
                print(f"  {name}: {status} ({seconds} s)", flush=True)
            statuses[name] = status
            if time.monotonic() > deadline:
                break
    finally:
        if server.poll() is None:
            os.killpg(server.pid, 9)  # the server and the children it forked
        server.wait()
    return statuses


def main(argv: list[str]) -> int:
    chosen = [t for t in TARGETS if not argv or any(word in t.name for word in argv)]
    if not chosen:
        print(f"no target matches {argv}; targets: {[t.name for t in TARGETS]}", file=sys.stderr)
        return 2
    for target in chosen:
        run(target)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
