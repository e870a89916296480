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
would count as a survivor. For a ``fresh`` target, every mutant mutmut did not kill is run
again, one fresh pytest process each, with ``MUTANT_UNDER_TEST`` set before anything is
imported.
"""

from __future__ import annotations

import fnmatch
import os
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


@dataclass(frozen=True)
class Target:
    name: str
    module: str
    tests: tuple[str, ...]
    methods: tuple[str, ...] = ()
    """Only the mutants of these methods are run and counted (empty: the whole module)."""
    fresh: bool = False
    """Runs every mutant mutmut did not kill again in a fresh process (import-time code)."""

    @property
    def patterns(self) -> list[str]:
        """mutmut's names of those mutants, as ``fnmatch`` patterns."""
        return [f"*ǁ{method}__mutmut_*" for method in self.methods]


TARGETS = (
    Target("equations", "selfex_marl/agents/equations.py", ("tests/agents/test_equations.py",)),
    Target("messages", "selfex_marl/messaging/messages.py",
           ("tests/messaging/test_messages.py", "tests/messaging/test_decoder_properties.py")),
    Target("lymphnode", "selfex_marl/agents/lymphnode.py", ("tests/agents/test_lymphnode.py",)),
    Target("schema", "selfex_marl/messaging/schema.py",
           ("tests/messaging/test_schema.py", "tests/messaging/test_messages.py",
            "tests/messaging/test_decoder_properties.py"), fresh=True),
    Target("framing", "selfex_marl/messaging/framing.py", ("tests/messaging/test_framing.py",), fresh=True),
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
        deadline = time.monotonic() + TIMEOUT
        try:
            subprocess.run([str(MUTMUT), "run", *target.patterns], cwd=work, env=env, timeout=TIMEOUT,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        except subprocess.TimeoutExpired:
            print(f"{target.name}: stopped after {TIMEOUT} s (MUTATION_TIMEOUT); scores are partial")
        listing = subprocess.run([str(MUTMUT), "results", "--all", "true"], cwd=work, env=env,
                                 capture_output=True, text=True).stdout
        statuses = dict(re.findall(r"^\s*(\S+): (\S.*)$", listing, flags=re.M))
        counted = {name: status for name, status in statuses.items()
                   if not target.patterns or any(fnmatch.fnmatch(name, p) for p in target.patterns)}
        if target.fresh and fresh_status(work, env, "", target.tests, deadline) != "survived":
            print(f"{target.name}: the tests fail in a fresh process without a mutant; no mutant rerun")
        elif target.fresh:
            for name in sorted(n for n, status in counted.items() if status != "killed"):
                counted[name] = fresh_status(work, env, name, target.tests, deadline)
        killed = sum(1 for s in counted.values() if s == "killed")
        survived = sorted(name for name, s in counted.items() if s == "survived")
        other = len(counted) - killed - len(survived)
        score = killed / max(1, killed + len(survived))
        print(f"{target.name} ({target.module}): {killed} killed, {len(survived)} survived, "
              f"{other} other (timeout/not checked): score {score:.0%}", flush=True)
        for name in survived:
            diff = subprocess.run([str(MUTMUT), "show", name], cwd=work, env=env,
                                  capture_output=True, text=True).stdout
            changed = [line for line in diff.splitlines() if line[:1] in "+-" and line[:3] not in ("+++", "---")]
            print(f"  {name.split('.')[-1]}: " + " -> ".join(line[1:].strip() for line in changed))


def fresh_status(work: Path, env: dict[str, str], mutant: str, tests: tuple[str, ...], deadline: float) -> str:
    """Runs ``tests`` against ``mutant`` in a new process, switched on before any import: its status."""
    left = deadline - time.monotonic()
    if left <= 0:
        return "not checked"
    try:
        done = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests],
                              cwd=work / "mutants", env={**env, "MUTANT_UNDER_TEST": mutant},
                              timeout=min(left, 300), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        return "timeout"
    return "survived" if done.returncode == 0 else "killed"  # a mutant that breaks the import is killed too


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
