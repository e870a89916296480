"""The executor: local processes and Ray give the same run records, bit for bit."""

from __future__ import annotations

import argparse
import concurrent.futures.process as process_pool
import threading
import time
from dataclasses import replace

import pytest

from selfex_marl.agents import SelfExConfig
from selfex_marl.config import CreatureConfig
from selfex_marl.cli.arguments import LOCAL_RAY, add_executor_arguments, executor_from
from selfex_marl.runtime.executor import LocalExecutor, RayExecutor
from selfex_marl.experiments.common.run_store import run_specs, RunSpec

PHYSICS = CreatureConfig(n_units=4)  # the shared small pre-experiment's creature


def _specs(small_pre_experiment, tmp_path):
    physics = replace(PHYSICS, max_intervals=3)
    selfex = SelfExConfig(expected_update="running_mean")
    specs = [RunSpec("SelfEx", "selfex", seed, 3, "table", physics, selfex, small_pre_experiment.key)
             for seed in (0, 1)]
    specs.append(RunSpec("Type2", "Type2", 0, 3, "table", physics, None, None))
    return [(spec, tmp_path / f"{spec.label}-{spec.seed}.json") for spec in specs]


def _comparable(records):
    return {path.name: {k: v for k, v in r.items() if k != "wall_seconds"} for path, r in records.items()}


def test_local_executor_writes_what_it_returns(small_pre_experiment, tmp_path) -> None:
    todo = _specs(small_pre_experiment, tmp_path)
    done = []
    with LocalExecutor(2) as executor:
        records, errors = run_specs(executor, todo, small_pre_experiment.cache_path.parent,
                                    lambda spec, record: done.append(spec.seed))
    assert errors == [] and len(records) == 3 and len(done) == 3
    for _, path in todo:
        assert path.exists()


def test_ray_gives_the_local_results(small_pre_experiment, tmp_path) -> None:
    pytest.importorskip("ray", reason="Ray is the optional extra selfex-marl[ray]")
    cache = small_pre_experiment.cache_path.parent
    (tmp_path / "local").mkdir()
    (tmp_path / "ray").mkdir()
    with LocalExecutor(2) as executor:
        local, _ = run_specs(executor, _specs(small_pre_experiment, tmp_path / "local"), cache)
    with RayExecutor(2) as executor:  # a local Ray instance with 2 CPUs
        assert executor.workers == 2
        remote, errors = run_specs(executor, _specs(small_pre_experiment, tmp_path / "ray"), cache)
    assert errors == []
    assert _comparable(remote) == _comparable(local)


def test_arguments_choose_the_executor() -> None:
    parser = argparse.ArgumentParser()
    add_executor_arguments(parser)
    assert parser.parse_args([]).ray is None
    assert parser.parse_args(["--ray"]).ray == LOCAL_RAY
    assert parser.parse_args(["--ray", "ray://head:10001"]).ray == "ray://head:10001"
    executor = executor_from(parser.parse_args(["--workers", "3"]))
    assert isinstance(executor, LocalExecutor) and executor.workers == 3
    executor.close()  # never started: nothing to free


def test_local_executor_refuses_no_workers() -> None:
    with pytest.raises(ValueError, match="workers"):
        LocalExecutor(0)


def test_stop_returns_only_once_the_pools_wakeup_pipe_is_closed(monkeypatch) -> None:
    """Python's exit hook for process pools writes to each pool's wake-up pipe without the pool's
    lock; were the pool's manager thread still closing that pipe (a loaded machine: SIGTERM during
    ``reproduce``), the write could hit the closed descriptor, ``OSError: [Errno 9] Bad file
    descriptor``. A slow close forces that ordering: ``stop`` must wait it out."""
    slow_close = process_pool._ThreadWakeup.close

    def close(self):
        time.sleep(1.0)
        slow_close(self)

    monkeypatch.setattr(process_pool._ThreadWakeup, "close", close)
    executor = LocalExecutor(1)
    running = executor.submit(time.sleep, 60)
    deadline = time.monotonic() + 60
    while not running.running() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert running.running()
    executor.stop()
    managers = [t for t in threading.enumerate() if isinstance(t, process_pool._ExecutorManagerThread)]
    assert [t for t in managers if t.is_alive()] == []
    assert all(wakeup._closed for wakeup in process_pool._threads_wakeups.values())  # the hook writes nothing
