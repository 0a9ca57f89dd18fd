"""TLS endpoints with the lab's sign-in: a self-signed certificate, a router listening on ``tls/``, clients
that trust it (and ones that do not). The certificate and key are named in the endpoints themselves."""

from __future__ import annotations

import datetime
import shutil
import socket
import subprocess
import time
from pathlib import Path

import pytest

from backend.access.acl import LabAccess
from backend.bus.keys import RigKeys
from backend.bus.record_files import list_files
from backend.bus.session import SessionError, open_session
from tests.labproc import free_port, helilab, stop, wait_for

K = RigKeys("default")


def self_signed(folder: Path) -> tuple[Path, Path]:
    """(certificate, key) for ``localhost`` and 127.0.0.1, valid a day: ``cryptography``, else ``openssl``."""
    cert, key = folder / "cert.pem", folder / "key.pem"
    try:
        import ipaddress

        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import NameOID
    except ImportError:
        if shutil.which("openssl") is None:
            pytest.fail("a self-signed certificate needs the 'cryptography' package or the openssl command")
        subprocess.run(["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256",
                        "-nodes", "-keyout", str(key), "-out", str(cert), "-days", "1", "-subj", "/CN=localhost",
                        "-addext", "subjectAltName=DNS:localhost,IP:127.0.0.1"], check=True, capture_output=True)
        return cert, key
    pk = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "localhost")])
    now = datetime.datetime.now(datetime.timezone.utc)
    crt = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(pk.public_key())
           .serial_number(x509.random_serial_number()).not_valid_before(now - datetime.timedelta(minutes=5))
           .not_valid_after(now + datetime.timedelta(days=1))
           .add_extension(x509.SubjectAlternativeName([x509.DNSName("localhost"),
                                                       x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]), False)
           .sign(pk, hashes.SHA256()))
    cert.write_bytes(crt.public_bytes(serialization.Encoding.PEM))
    key.write_bytes(pk.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                     serialization.NoEncryption()))
    return cert, key


@pytest.fixture(scope="module")
def tls_lab(tmp_path_factory, bus_tier):
    d = tmp_path_factory.mktemp("tls")
    cert, key = self_signed(d)
    access = LabAccess.create(d / "access.json", ["default"])
    port = free_port()
    listen = f"tls/localhost:{port}#listen_certificate_file={cert};listen_private_key_file={key}"
    trusted = f"tls/localhost:{port}#root_ca_certificate_file={cert}"
    router = helilab("router", "--listen", listen, "--lab-config", str(d / "access.json"))

    def listening() -> bool:
        if router.poll() is not None:
            raise RuntimeError(f"the router exited: {stop(router)}")
        with socket.socket() as s:
            return s.connect_ex(("127.0.0.1", port)) == 0

    wait_for(listening, 30, "the TLS router")
    yield access, port, trusted, d
    out = stop(router)
    assert "Traceback" not in out, out


def test_signed_in_clients_talk_over_tls(tls_lab):
    access, _, trusted, _ = tls_lab
    got: list[bytes] = []
    with open_session("client", connect=[trusted], auth=access.credentials("observer")) as rx, \
            open_session("client", connect=[trusted], auth=access.credentials("backend")) as tx:
        sub = rx.declare_subscriber(K.telemetry, lambda s: got.append(s.payload.to_bytes()))
        time.sleep(0.4)
        for _ in range(5):
            tx.put(K.telemetry, b"over tls")
            tx.put(K.arm, b"{}")                  # the backend may not arm, over TLS as over TCP
            time.sleep(0.05)
        time.sleep(0.4)
        sub.undeclare()
    assert b"over tls" in got and b"{}" not in got


@pytest.mark.parametrize("how", ["no_ca", "plain_tcp", "wrong_password"])
def test_a_client_that_does_not_trust_or_sign_in_is_refused(tls_lab, how, monkeypatch):
    access, port, trusted, _ = tls_lab
    monkeypatch.setattr("backend.bus.session.CONNECT_TIMEOUT_S", 2.0)
    endpoint = {"no_ca": f"tls/localhost:{port}", "plain_tcp": f"tcp/127.0.0.1:{port}"}.get(how, trusted)
    auth = ("console", "wrong password") if how == "wrong_password" else access.credentials("console")
    with pytest.raises(SessionError):
        with open_session("client", connect=[endpoint], auth=auth):
            pass


def test_a_lab_command_connects_over_tls(tls_lab):
    """``helilab record --connect tls/...`` signs in as the recorder; the console lists its files."""
    access, _, trusted, d = tls_lab
    rec = helilab("record", "--service", "--connect", trusted, "--lab-config", str(access.path),
                  "--out", str(d / "recordings"))
    try:
        with open_session("client", connect=[trusted], auth=access.credentials("console")) as co:
            deadline = time.monotonic() + 30
            while True:
                try:
                    assert list_files(co, "default", timeout=1.0) == []
                    break
                except TimeoutError:
                    if time.monotonic() > deadline or rec.poll() is not None:
                        raise
    finally:
        out = stop(rec)
    assert "Traceback" not in out, out
