"""A corrupt pre-experiment cache is detected, named and rebuilt, never a traceback or a wrong repertoire."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from selfex_marl.agents.config import SelfExConfig
from selfex_marl.cli import main
from selfex_marl.config import CreatureConfig
from selfex_marl.runtime.pre_experiment import (
    CacheWarning,
    PreExperimentConfig,
    run_pre_experiment,
)

PHYSICS = CreatureConfig(n_units=2)
SELFEX = SelfExConfig(n_antibodies=10, antibodies_per_pattern=2)
SETTINGS = PreExperimentConfig(intervals_per_pattern=3)


def _run(cache):
    return run_pre_experiment(PHYSICS, SELFEX, SETTINGS, cache_dir=cache)


def _same(a, b) -> bool:
    return all(np.array_equal(getattr(x, f), getattr(y, f)) for x, y in zip(a, b, strict=True)
               for f in ("conditions", "actions", "expected_distance", "energy", "origin"))


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """A cache folder with one good file, its bytes and the repertoires it holds."""
    cache = tmp_path_factory.mktemp("cache")
    result = _run(cache)
    return cache, result.cache_path.read_bytes(), result.repertoires


def _truncated(good: bytes, path) -> None:
    path.write_bytes(good[: len(good) // 2])


def _wrong_keys(good: bytes, path) -> None:
    with np.load(path) as data:
        arrays = dict(data)
    arrays["0_surprise"] = arrays.pop("0_energy")
    np.savez(path, **arrays)


def _other_key(good: bytes, path) -> None:
    with np.load(path) as data:
        arrays = dict(data)
    arrays["key"] = np.array("0123456789abcdef")
    np.savez(path, **arrays)


def _object_array(good: bytes, path) -> None:
    with np.load(path) as data:
        arrays = dict(data)
    arrays["0_energy"] = np.array([{"x": 1}] * 10, dtype=object)
    np.savez(path, **arrays)


def _bad_values(good: bytes, path) -> None:
    with np.load(path) as data:
        arrays = dict(data)
    arrays["1_energy"] = np.full(10, 7.0)  # EnC outside [0, 2]: the repertoire's own check
    np.savez(path, **arrays)


CORRUPTIONS = {
    "truncated": _truncated,
    "empty": lambda good, path: path.write_bytes(b""),
    "random bytes": lambda good, path: path.write_bytes(np.random.default_rng(0).bytes(5000)),
    "wrong keys": _wrong_keys,
    "another key": _other_key,
    "pickled object": _object_array,
    "bad values": _bad_values,
}


@pytest.mark.parametrize("corrupt", CORRUPTIONS.values(), ids=CORRUPTIONS.keys())
def test_a_corrupt_cache_is_rebuilt_with_a_warning_naming_the_file(built, corrupt):
    cache, good, repertoires = built
    path = next(cache.glob("pre_experiment-*.npz"))
    corrupt(good, path)
    with pytest.warns(CacheWarning, match=f"pre-experiment cache {str(path)!r} is unreadable .*rebuilding it"):
        result = _run(cache)
    assert not result.from_cache and _same(result.repertoires, repertoires)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the rebuilt file is read back without a warning
        again = _run(cache)
    assert again.from_cache and _same(again.repertoires, repertoires)


def test_the_warning_never_passes_on_numpys_advice_to_unpickle(built):
    cache, good, _ = built
    path = next(cache.glob("pre_experiment-*.npz"))
    _object_array(good, path)
    with pytest.warns(CacheWarning) as record:
        _run(cache)
    assert "allow_pickle" not in str(record[0].message)


def test_the_command_prints_one_warning_line_and_goes_on(tmp_path, capsys):
    argv = ["--physics", "n_units=2", "--selfex", "n_antibodies=10", "--selfex", "antibodies_per_pattern=2",
            "run", "--intervals", "1", "--cache-dir", str(tmp_path)]
    first = run_pre_experiment(PHYSICS, SELFEX, cache_dir=tmp_path)  # the command's default settings
    first.cache_path.write_bytes(b"garbage")
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert f"selfex run: warning: pre-experiment cache {str(first.cache_path)!r} is unreadable" in err
    assert "Traceback" not in err
