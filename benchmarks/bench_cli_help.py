"""How long ``selfex --help`` and ``selfex run --help`` take, against a bare Python start.

    .venv/bin/python benchmarks/bench_cli_help.py [--repeats 7]

Each command runs in a fresh interpreter, interleaved with the baseline (``python -c
pass``); CPU time (user + system of the child) is reported beside wall time, as the
machine's other load moves it far less. The last line is the median CPU-time ratio of
``selfex --help`` over the bare start (target: <= 3, i.e. no heavy library imported).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

COMMANDS = {
    "python -c pass": [sys.executable, "-c", "pass"],
    "selfex --help": [sys.executable, "-m", "selfex_marl.cli", "--help"],
    "selfex run --help": [sys.executable, "-m", "selfex_marl.cli", "run", "--help"],
}


def timed(argv: list[str]) -> tuple[float, float]:
    """Wall and CPU seconds of one run of ``argv``."""
    before, start = os.times(), time.perf_counter()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL)
    wall, after = time.perf_counter() - start, os.times()
    return wall, (after.children_user - before.children_user) + (after.children_system - before.children_system)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    samples: dict[str, list[tuple[float, float]]] = {name: [] for name in COMMANDS}
    for _ in range(args.repeats):
        for name, argv in COMMANDS.items():
            samples[name].append(timed(argv))
    medians = {name: (statistics.median(w for w, _ in s), statistics.median(c for _, c in s)) for name, s in samples.items()}
    for name, (wall, cpu) in medians.items():
        print(f"{name:20s} wall {wall * 1000:7.1f} ms   cpu {cpu * 1000:7.1f} ms")
    print(f"selfex --help / bare python, CPU time: {medians['selfex --help'][1] / medians['python -c pass'][1]:.2f}")


if __name__ == "__main__":
    main()
