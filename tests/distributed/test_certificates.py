"""Certificates the user gives: ``selfex run --listen --cert/--key`` and ``selfex unit --ca``, over 127.0.0.1.

An authority and one certificate it signed for 127.0.0.1 (presented by the environment
and by every unit: here all listen on that address), made with ``openssl`` as a user would.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.distributed.runs import inprocess_json
from tests.golden_compare import without_provenance

from selfex_marl.cli.main import main
from selfex_marl.distributed.auth import create_secret_file

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="making the test certificates needs openssl")
CLI = [sys.executable, "-m", "selfex_marl.cli"]
N_UNITS = 4  # the shared pre-experiment's
EC = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-days", "1"]


def openssl(*args: str) -> None:
    subprocess.run(["openssl", *args], check=True, capture_output=True, timeout=60)


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> Path:
    """``ca.pem`` (the authority), ``cert.pem``/``key.pem`` (signed by it, for IP 127.0.0.1), ``other-ca.pem``."""
    folder = tmp_path_factory.mktemp("pki")
    for name in ("ca", "other-ca"):
        openssl("req", "-x509", *EC, "-subj", f"/CN={name}", "-keyout", str(folder / f"{name}.key"),
                "-out", str(folder / f"{name}.pem"))
    openssl("req", "-x509", *EC, "-CA", str(folder / "ca.pem"), "-CAkey", str(folder / "ca.key"), "-subj", "/CN=unit",
            "-addext", "subjectAltName=IP:127.0.0.1", "-addext", "basicConstraints=critical,CA:FALSE",
            "-keyout", str(folder / "key.pem"), "-out", str(folder / "cert.pem"))
    return folder


class JoinedRun:
    """``selfex run --listen 127.0.0.1:0`` with the user's certificate; its units join it with ``selfex unit``."""

    def __init__(self, folder: Path, pki: Path, cache: Path, intervals: int) -> None:
        self.folder, self.pki, self.cache = folder, pki, cache
        self.secret = folder / "run.secret"
        create_secret_file(self.secret)
        self.env = subprocess.Popen(
            [*CLI, "--physics", f"n_units={N_UNITS}", "run", "--transport", "tcp", "--listen", "127.0.0.1:0",
             "--secret-file", str(self.secret), *self.own_certificate(), "--repertoires", str(cache),
             "--intervals", str(intervals), "--json", str(folder / "tcp.json"), "--wait", "120"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines = [self.env.stdout.readline()]
        found = re.search(r"127\.0\.0\.1:(\d+) \(TLS\)", self.lines[0])
        assert found, f"the environment does not say where it listens: {self.lines}"
        self.port = int(found.group(1))
        threading.Thread(target=lambda: self.lines.extend(self.env.stdout), daemon=True).start()
        self.units: list[subprocess.Popen] = []

    def own_certificate(self) -> list[str]:
        return ["--cert", str(self.pki / "cert.pem"), "--key", str(self.pki / "key.pem")]

    def unit(self, k: int, ca: str) -> subprocess.Popen:
        """Starts unit ``k``, checking the listeners it calls against ``ca`` (a file of :func:`pki`)."""
        process = subprocess.Popen(
            [*CLI, "unit", "--join", f"127.0.0.1:{self.port}", "--unit", f"unit_{k}", "--secret-file", str(self.secret),
             "--repertoires", str(self.cache), "--listen", "127.0.0.1:0", *self.own_certificate(),
             "--ca", str(self.pki / ca), "--timeout", "20"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self.units.append(process)
        return process

    def close(self) -> None:
        for process in [self.env, *self.units]:
            if process.poll() is None:
                process.kill()
            process.wait(10)


@pytest.fixture
def joined(tmp_path, pki, pre):
    made: list[JoinedRun] = []
    yield lambda intervals: made.append(JoinedRun(tmp_path, pki, pre.cache_path, intervals)) or made[-1]
    for run in made:
        run.close()


def test_the_users_certificates_checked_against_their_authority_give_the_inprocess_run(tmp_path, pre, joined):
    run = joined(3)
    stranger = run.unit(1, "other-ca.pem")  # the environment's certificate is not signed by this one
    assert stranger.wait(60) == 1
    said = stranger.stderr.read()
    assert f"unit_1: refused the environment: 127.0.0.1:{run.port} presented a certificate that --ca does not " \
           "vouch for: unable to get local issuer certificate" in said, said
    units = [run.unit(k, "ca.pem") for k in range(N_UNITS)]
    assert run.env.wait(120) == 0, run.lines[-10:]
    assert [u.wait(30) for u in units] == [0] * N_UNITS, [u.stderr.read() for u in units]
    assert sum("joined" in line for line in run.lines) == N_UNITS  # the stranger never joined
    result = json.loads((tmp_path / "tcp.json").read_text())
    assert without_provenance(result) == without_provenance(inprocess_json(tmp_path, N_UNITS, pre.cache_path, 3))


@pytest.mark.parametrize("broken, said", [
    ("cert", "--cert {missing!r} cannot be read: No such file or directory"),
    ("key", "--key {folder!r} cannot be read: Is a directory"),
    ("mismatch", "cannot be used: [X509: KEY_VALUES_MISMATCH]"),
])
def test_a_certificate_or_key_that_cannot_be_used_stops_the_run_naming_it(tmp_path, pki, broken, said, capsys):
    cert, key = str(pki / "cert.pem"), str(pki / "key.pem")
    missing = str(tmp_path / "missing.pem")
    cert, key = {"cert": (missing, key), "key": (cert, str(tmp_path)), "mismatch": (cert, str(pki / "ca.key"))}[broken]
    start = time.monotonic()
    assert main(["run", "--transport", "tcp", "--listen", "127.0.0.1:0", "--secret-file", str(tmp_path / "s"),
                 "--cert", cert, "--key", key]) == 2
    assert time.monotonic() - start < 10  # refused before any pre-experiment or wait
    assert said.format(missing=missing, folder=str(tmp_path)) in capsys.readouterr().err


def test_a_unit_whose_authority_file_cannot_be_read_stops_naming_it(tmp_path, capsys):
    secret = tmp_path / "run.secret"
    create_secret_file(secret)
    missing = tmp_path / "ca.pem"
    assert main(["unit", "--join", "127.0.0.1:9", "--unit", "unit_0", "--secret-file", str(secret),
                 "--ca", str(missing)]) == 2
    assert f"selfex unit: error: --ca {str(missing)!r} cannot be read: No such file or directory" in \
        capsys.readouterr().err
