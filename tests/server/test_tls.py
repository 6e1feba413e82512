"""TLS and pairing: the self-signed certificate, uvicorn serving HTTPS, Secure cookie and HSTS, and
the refusal of plain HTTP beyond loopback."""

from __future__ import annotations

import argparse
import contextlib
import ipaddress
import socket
import ssl
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import uvicorn
from cryptography import x509

from server import tls
from server.app import create_app
from server.cli import main as cli_main
from server.commands import listener_for
from server.db.engine import Database
from server.db.models import User
from server.settings import Settings
from tests.helpers.net import free_port
from tests.helpers.server import PASSWORD, USERS, make_settings, password_hash


def add_user(settings: Settings, name: str) -> None:
    """One of the conftest USERS, with PASSWORD, for tests that run their own server."""
    database = Database(settings.db_url)
    with database.session() as db:
        db.add(User(username=name, role=USERS[name].value, password_hash=password_hash()))
    database.dispose()


@contextlib.contextmanager
def serve_in_thread(app: Any, **config: Any) -> Iterator[int]:
    """uvicorn on a free loopback port in a thread (its own event loop) until the block ends."""
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_config=None, lifespan="on", **config))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30.0
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError("uvicorn did not start")
        time.sleep(0.05)
    try:
        yield port
    finally:
        server.should_exit = True
        thread.join(15)


def _args(**values: Any) -> argparse.Namespace:
    defaults = {"tls": False, "certfile": None, "keyfile": None, "insecure_http": False, "command": "serve"}
    return argparse.Namespace(**{**defaults, **values})


def test_certificate_is_made_once_and_reused(tmp_path: Path) -> None:
    first = tls.ensure_self_signed(tmp_path, "127.0.0.1")
    assert first.generated and first.certfile.is_file() and first.keyfile.is_file()
    assert (first.keyfile.stat().st_mode & 0o777) == 0o600
    assert "localhost" in first.dns_names and socket.gethostname().lower() in first.dns_names
    assert {"127.0.0.1", "::1"} <= set(first.ip_addresses)
    cert = x509.load_pem_x509_certificate(first.certfile.read_bytes())
    assert first.fingerprint_sha256 == tls.fingerprint(cert) and len(first.fingerprint_sha256) == 95
    again = tls.ensure_self_signed(tmp_path, "127.0.0.1")
    assert not again.generated and again.fingerprint_sha256 == first.fingerprint_sha256
    # a bound address the certificate does not name makes a new one
    other = tls.ensure_self_signed(tmp_path, "127.0.0.2")
    assert (
        other.generated and "127.0.0.2" in other.ip_addresses and other.fingerprint_sha256 != first.fingerprint_sha256
    )


def test_bad_certificate_files_are_named(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="not found"):
        tls.load(tmp_path / "missing.pem", tmp_path / "key.pem")
    (tmp_path / "c.pem").write_text("not a certificate")
    (tmp_path / "k.pem").write_text("x")
    with pytest.raises(ValueError, match="not a PEM certificate"):
        tls.load(tmp_path / "c.pem", tmp_path / "k.pem")


def test_plain_http_beyond_loopback_needs_the_flag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    settings = make_settings(tmp_path, host="0.0.0.0")
    with pytest.raises(ValueError, match="refusing plain HTTP on 0.0.0.0"):
        listener_for(_args(), settings)
    assert listener_for(_args(insecure_http=True), settings).certfile is None and not settings.https
    assert listener_for(_args(), make_settings(tmp_path / "lo")).certfile is None  # loopback: fine
    with pytest.raises(ValueError, match="go together"):
        listener_for(_args(certfile="c.pem"), settings)
    assert cli_main(["serve", "--host", "0.0.0.0", "--data-dir", str(tmp_path / "cli")]) == 2
    err = capsys.readouterr().err
    assert "refusing plain HTTP" in err and "--tls" in err and "--insecure-http" in err


def test_tls_listener_prints_the_qr_code_and_fingerprint(tmp_path: Path) -> None:
    settings = make_settings(tmp_path, host="127.0.0.1", port=8443)
    listener = listener_for(_args(tls=True), settings)
    cert = tls.load(Path(str(listener.certfile)), Path(str(listener.keyfile)))
    assert settings.https
    assert "https://127.0.0.1:8443/" in listener.banner and cert.fingerprint_sha256 in listener.banner
    assert "█" in listener.banner or "▀" in listener.banner  # the QR code in terminal blocks
    # the user's own certificate is served as given
    given = listener_for(_args(certfile=str(cert.certfile), keyfile=str(cert.keyfile)), make_settings(tmp_path / "b"))
    assert given.certfile == str(cert.certfile)


def test_pairing_url_shows_a_reachable_address() -> None:
    assert tls.pairing_url("127.0.0.1", 8443) == "https://127.0.0.1:8443/"
    shown = tls.pairing_url("0.0.0.0", 8443).removeprefix("https://").split(":")[0]
    assert shown != "0.0.0.0"
    with contextlib.suppress(ValueError):
        assert not ipaddress.ip_address(shown).is_unspecified


def test_uvicorn_serves_https_with_secure_cookie_and_hsts(tmp_path: Path) -> None:
    settings = make_settings(tmp_path, https=True)
    cert = tls.ensure_self_signed(settings.data_dir, "127.0.0.1")
    trust = ssl.create_default_context(cafile=str(cert.certfile))
    add_user(settings, "op1")
    app = create_app(settings)
    with serve_in_thread(app, ssl_certfile=str(cert.certfile), ssl_keyfile=str(cert.keyfile)) as port:
        with httpx.Client(base_url=f"https://127.0.0.1:{port}", verify=trust) as client:
            health = client.get("/api/health")
            assert health.status_code == 200
            assert health.headers["strict-transport-security"].startswith("max-age=")
            login = client.post("/api/auth/login", json={"username": "op1", "password": PASSWORD})
            assert login.status_code == 200
            assert "secure" in login.headers["set-cookie"].lower().split("; ")
            # the peer certificate is the one whose fingerprint the terminal printed
            with (
                socket.create_connection(("127.0.0.1", port)) as raw,
                trust.wrap_socket(raw, server_hostname="localhost") as s,
            ):
                der = s.getpeercert(binary_form=True)
            assert der is not None and tls.fingerprint(x509.load_der_x509_certificate(der)) == cert.fingerprint_sha256
        # and a client that does not trust it is refused
        with httpx.Client(base_url=f"https://127.0.0.1:{port}") as untrusting, pytest.raises(httpx.ConnectError):
            untrusting.get("/api/health")


def test_plain_http_has_neither_hsts_nor_a_secure_cookie(tmp_path: Path) -> None:
    from fastapi.testclient import TestClient

    settings = make_settings(tmp_path)
    add_user(settings, "op1")
    with TestClient(create_app(settings)) as client:
        assert "strict-transport-security" not in client.get("/api/health").headers
        login = client.post("/api/auth/login", json={"username": "op1", "password": PASSWORD})
        assert login.status_code == 200 and "secure" not in login.headers["set-cookie"].lower().split("; ")
