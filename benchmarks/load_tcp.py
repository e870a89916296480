"""Load: many ``selfex run --transport tcp`` at once on this machine, each checked against the in-process run.

Starts ``--runs`` runs of ``--units`` units each (one environment and one agent process
per unit each: 10 x 10 is 110 processes) at the same moment, every one with the same
seed and pre-experiment file, and compares each run's JSON (less its provenance) with
the in-process run's. Prints one line per run (exit status, wall time, equal or not, the
first lines of its stderr when it failed), the highest 1-minute load average seen, and
as its last line how many runs gave the in-process result. Not a test: on 2 cores 10 x 10
takes minutes; ``tests/distributed/test_load.py`` runs a smaller one.

    .venv/bin/python benchmarks/load_tcp.py [--runs 10] [--units 10] [--intervals 5]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from selfex_marl.config import CreatureConfig
from selfex_marl.runtime.pre_experiment import PreExperimentConfig, run_pre_experiment


def without_provenance(result: dict) -> dict:
    return {k: v for k, v in result.items() if k != "provenance"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--units", type=int, default=10)
    parser.add_argument("--intervals", type=int, default=5)
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="selfex-load-"))
    pre = run_pre_experiment(CreatureConfig(n_units=args.units), settings=PreExperimentConfig(intervals_per_pattern=10),
                             cache_dir=folder)
    run = [sys.executable, "-m", "selfex_marl.cli", "--physics", f"n_units={args.units}", "run", "--repertoires",
           str(pre.cache_path), "--intervals", str(args.intervals)]
    subprocess.run([*run, "--json", str(folder / "inprocess.json")], check=True, stdout=subprocess.DEVNULL)
    reference = without_provenance(json.loads((folder / "inprocess.json").read_text()))
    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} before; {args.runs} runs of {args.units} units "
          f"over tcp at once, {args.intervals} intervals each", flush=True)
    start = time.monotonic()
    runs = [subprocess.Popen([*run, "--transport", "tcp", "--json", str(folder / f"tcp{k}.json")],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
            for k in range(args.runs)]
    peak, ended = os.getloadavg()[0], {}
    while len(ended) < len(runs):
        for k, process in enumerate(runs):
            if k not in ended and process.poll() is not None:
                ended[k] = time.monotonic() - start
        peak = max(peak, os.getloadavg()[0])
        time.sleep(0.5)
    equal = 0
    for k, process in enumerate(runs):
        out = folder / f"tcp{k}.json"
        same = process.returncode == 0 and out.exists() and without_provenance(json.loads(out.read_text())) == reference
        equal += same
        said = "" if same else " | " + " | ".join(process.stderr.read().strip().splitlines()[-3:])
        print(f"run {k}: status {process.returncode}, {ended[k]:.1f} s, "
              f"{'equals' if same else 'DIFFERS FROM'} the in-process run{said}")
    print(f"highest load average seen {peak:.1f}")
    print(f"{equal}/{args.runs} runs of {args.units} units over tcp at once gave the in-process result "
          f"(all ended within {max(ended.values()):.0f} s)")


if __name__ == "__main__":
    main()
