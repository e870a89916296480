"""TLS for the connections of a run that leave 127.0.0.1: the standard library's ``ssl``.

A listener (the environment's, each unit's neighbour listener) presents a certificate:
the user's (``--cert`` / ``--key``), or one the process makes at start
(:func:`make_certificate`, with the ``openssl`` command-line tool: the standard library
can parse and use certificates but not make them, and ``openssl`` is the tool of the very
library ``ssl`` is built on, so it adds no Python dependency). A caller checks the
certificate against ``--ca`` when given (the usual chain and host-name check), and in any
case against the listener's ``Challenge`` proof (:mod:`~selfex_marl.distributed.auth`),
which covers the certificate's SHA-256 (:func:`binding`): only a holder of the run's secret
can vouch for a certificate, so a made certificate needs no authority.
"""

from __future__ import annotations

import hashlib
import ipaddress
import shutil
import ssl
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path


class TlsError(ValueError):
    """A certificate, key or authority that cannot be used (the message names the file)."""


def binding(der: bytes) -> str:
    """The SHA-256, hex, of a DER certificate: what a ``Challenge`` proof covers."""
    return hashlib.sha256(der).hexdigest()


def peer_binding(transport: object) -> str:
    """The binding of the certificate the other end presented; "" on a plaintext connection."""
    ssl_object = transport.get_extra_info("ssl_object")  # type: ignore[attr-defined]
    if ssl_object is None:
        return ""
    return binding(ssl_object.getpeercert(binary_form=True))


def make_certificate(directory: Path, host: str) -> tuple[Path, Path]:
    """Makes a fresh EC key and a self-signed certificate for ``host`` (valid 30 days) in ``directory``.

    Raises:
        TlsError: no ``openssl`` command on ``PATH``, or it failed.
    """
    openssl = shutil.which("openssl")
    if openssl is None:
        raise TlsError("making a TLS certificate needs the openssl command (apt-get install openssl), "
                       "or give one with --cert and --key")
    cert, key = directory / "cert.pem", directory / "key.pem"
    command = [openssl, "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
               "-days", "30", "-subj", "/CN=selfex-marl", "-keyout", str(key), "-out", str(cert)]
    try:
        address = ipaddress.ip_address(host)
        if not address.is_unspecified:
            command += ["-addext", f"subjectAltName=IP:{address}"]
    except ValueError:
        command += ["-addext", f"subjectAltName=DNS:{host}"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=60)
    if done.returncode != 0:
        raise TlsError(f"openssl could not make a certificate: {done.stderr.strip()}")
    return cert, key


@dataclass(frozen=True)
class Tls:
    """One process's TLS: what it presents as a listener, and how it checks the listeners it calls."""

    server: ssl.SSLContext
    client: ssl.SSLContext
    own_binding: str
    """:func:`binding` of the certificate this process presents."""


def tls_config(host: str, cert: Path | None = None, key: Path | None = None, ca: Path | None = None) -> Tls:
    """The TLS of a process listening on ``host``: ``cert`` and ``key`` (both or neither: then made
    here), and ``ca``, the authority the listeners it calls must be signed by (None: the
    ``Challenge`` proof alone vouches for them).

    Raises:
        TlsError: naming the file that could not be read or used.
    """
    if (cert is None) != (key is None):
        raise TlsError("give both --cert and --key, or neither (then the run makes its own)")
    for option, path in (("--cert", cert), ("--key", key), ("--ca", ca)):
        if path is not None:
            _check_readable(option, Path(path))
    server = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    server.minimum_version = ssl.TLSVersion.TLSv1_2
    with tempfile.TemporaryDirectory(prefix="selfex-tls-") as made:  # the key is read, then removed
        if cert is None:
            cert, key = make_certificate(Path(made), host)
        try:
            server.load_cert_chain(cert, key)
            pem = Path(cert).read_text()
            end = "-----END CERTIFICATE-----"
            der = ssl.PEM_cert_to_DER_cert(pem[:pem.index(end) + len(end)])  # the first of a chain is ours
        except (OSError, ssl.SSLError, ValueError) as exc:
            raise TlsError(f"--cert {str(cert)!r} / --key {str(key)!r} cannot be used: {exc}") from None
    client = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    client.minimum_version = ssl.TLSVersion.TLSv1_2
    if ca is None:
        client.check_hostname, client.verify_mode = False, ssl.CERT_NONE
    else:
        try:
            client.load_verify_locations(cafile=ca)
        except (OSError, ssl.SSLError) as exc:
            raise TlsError(f"--ca {str(ca)!r} cannot be used: {exc}") from None
    return Tls(server, client, binding(der))


def _check_readable(option: str, path: Path) -> None:
    """Raises TlsError naming ``option`` and ``path`` when the file cannot be opened for reading."""
    try:
        with path.open("rb"):
            pass
    except OSError as exc:
        raise TlsError(f"{option} {str(path)!r} cannot be read: {exc.strerror or exc}") from None
