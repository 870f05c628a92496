"""Authenticated disturbance channel: the shipped Zenoh configs (examples/zenoh/) on a real
vehicle process.

usrpwd + access control: a peer without credentials, or with a wrong password, cannot open a
session; an authenticated "viewer" sees the vehicle but its put is denied; in every case the
vehicle's active set and its document counter are unchanged and the refusal is visible (the
tool's exit 3 and message naming the endpoint, without a Rust source path; the vehicle's
stderr with RUST_LOG set). The "operator" puts, and the vehicle applies the document. TLS
likewise, with a certificate made in the test (cryptography): the operator with the CA
connects, a client that does not trust the CA cannot.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from vehicle.launch import launch_vehicle
from zenoh_support import free_port, shipped_config

pytestmark = pytest.mark.sitl

RUST_LOG = ("zenoh_transport::unicast::establishment::accept=debug,"
            "zenoh::net::routing::interceptor::access_control=trace")
STEP = ["step", "--channel", "z", "--amplitude", "0.3", "--start-s", "0"]


def _gcs(*args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs_tools.cli", "disturb", *args],
                          capture_output=True, text=True, timeout=timeout_s)


def _vehicle(config: Path):
    import os
    env = dict(os.environ, RUST_LOG=RUST_LOG)
    return launch_vehicle("--clock", "realtime", "--zenoh-config", str(config),
                          "--vehicle-name", "quad1", no_zenoh=False, env=env)


def _active(operator_cfg: Path) -> dict:
    r = _gcs("show", "--zenoh-config", str(operator_cfg), "--timeout-s", "10")
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_usrpwd_and_acl_let_only_the_operator_put(tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    vcfg = shipped_config(tmp_path, "vehicle-secure.json5", ep)
    operator = shipped_config(tmp_path, "gcs-operator.json5", ep)
    viewer = shipped_config(tmp_path, "gcs-viewer.json5", ep)
    wrong = tmp_path / "wrong.json5"
    wrong.write_text(operator.read_text().replace("change-me-operator", "guess"))
    with _vehicle(vcfg) as v:
        # no credentials at all (the tool's default client session), then a wrong password
        for args in (["--connect", ep], ["--zenoh-config", str(wrong)]):
            r = _gcs(*STEP, *args, "--timeout-s", "3")
            assert r.returncode == 3, r.stderr
            assert f"cannot connect to {ep}" in r.stderr and ".rs:" not in r.stderr, r.stderr
        # authenticated but not allowed to put: the vehicle never sees the document
        r = _gcs(*STEP, "--zenoh-config", str(viewer), "--timeout-s", "3")
        assert r.returncode == 3 and "no answer" in r.stderr, r.stderr
        before = _active(viewer)  # the viewer may read
        assert before["active"]["disturbances"] == [] and before["stats"]["received"] == 0
        # the operator may
        r = _gcs(*STEP, "--zenoh-config", str(operator), "--wait-applied", "--timeout-s", "10")
        assert r.returncode == 0 and r.stdout.startswith("applied"), r.stderr
        after = _active(operator)
        assert after["stats"]["received"] == 1
        assert after["active"]["disturbances"][0]["amplitude"] == 0.3
        logged = ("Invalid password", "Expected extension", "Username(viewer)",
                  "unauthorized to Put (ingress)")
        deadline = time.monotonic() + 10  # the vehicle's log lines, however late they come
        while not all(t in v.stderr() for t in logged) and time.monotonic() < deadline:
            time.sleep(0.05)
        err = v.stderr()
    assert "Invalid password" in err  # the wrong password, in the vehicle's log
    assert "Expected extension" in err  # the peer with no credentials
    assert "Username(viewer)" in err and "unauthorized to Put (ingress)" in err


def _certificates(tmp: Path) -> dict[str, str]:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    def name(cn):
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    now = datetime.datetime.now(datetime.timezone.utc)

    def certificate(subject, issuer, public_key, signing_key, *extensions):
        b = (x509.CertificateBuilder().subject_name(name(subject)).issuer_name(name(issuer))
             .public_key(public_key).serial_number(x509.random_serial_number())
             .not_valid_before(now).not_valid_after(now + datetime.timedelta(days=1)))
        for ext, critical in extensions:
            b = b.add_extension(ext, critical=critical)
        return b.sign(signing_key, hashes.SHA256())

    ca_ext = (x509.BasicConstraints(ca=True, path_length=None), True)
    ca_key, other_key, key = (ec.generate_private_key(ec.SECP256R1()) for _ in range(3))
    ca = certificate("quadsto test CA", "quadsto test CA", ca_key.public_key(), ca_key, ca_ext)
    other_ca = certificate("someone else", "someone else", other_key.public_key(), other_key,
                           ca_ext)
    san = x509.SubjectAlternativeName([x509.DNSName("localhost"),
                                       x509.IPAddress(ipaddress.ip_address("127.0.0.1"))])
    cert = certificate("localhost", "quadsto test CA", key.public_key(), ca_key, (san, False))
    pem = serialization.Encoding.PEM
    files = {"ca.pem": ca.public_bytes(pem), "vehicle.pem": cert.public_bytes(pem),
             "other-ca.pem": other_ca.public_bytes(pem),
             "vehicle.key": key.private_bytes(pem, serialization.PrivateFormat.PKCS8,
                                              serialization.NoEncryption())}
    for n, data in files.items():
        (tmp / n).write_bytes(data)
    return {n: str(tmp / n) for n in files}


def test_tls_with_credentials_from_a_certificate_made_here(tmp_path):
    certs = _certificates(tmp_path)
    ep = f"tls/localhost:{free_port()}"
    vcfg = shipped_config(tmp_path, "vehicle-tls.json5", ep,
                          **{"vehicle.key": certs["vehicle.key"],
                             "vehicle.pem": certs["vehicle.pem"]})
    operator = shipped_config(tmp_path, "gcs-operator-tls.json5", ep,
                              **{"ca.pem": certs["ca.pem"]})
    stranger = tmp_path / "stranger.json5"
    stranger.write_text(operator.read_text().replace(certs["ca.pem"], certs["other-ca.pem"]))
    with _vehicle(vcfg):
        r = _gcs(*STEP, "--zenoh-config", str(stranger), "--timeout-s", "3")
        assert r.returncode == 3 and f"cannot connect to {ep}" in r.stderr, r.stderr
        r = _gcs(*STEP, "--zenoh-config", str(operator), "--wait-applied", "--timeout-s", "10")
        assert r.returncode == 0 and r.stdout.startswith("applied"), r.stderr
        after = _active(operator)
        assert after["stats"]["received"] == 1


def test_zenoh_errors_lose_the_rust_source_path():
    from vehicle.zenoh_channel import zenoh_error_text
    exc = RuntimeError("Unable to connect to any of [Single(tcp/127.0.0.1:7447)]!  at "
                       "/root/.cargo/git/checkouts/zenoh-9c5/cc83980/zenoh/src/net/runtime/"
                       "orchestrator.rs:447.")
    assert zenoh_error_text(exc) == "Unable to connect to any of [Single(tcp/127.0.0.1:7447)]"
