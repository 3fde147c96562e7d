"""Zenoh's own TLS for multi-host missions (docs/security.md): certificates from files, generated here with the
openssl CLI into tmp_path. A peer with a certificate signed by the mission's CA connects and its samples arrive;
one without TLS settings, or with a certificate from another CA, never joins. Real Zenoh sessions on loopback."""

from __future__ import annotations

import shutil
import subprocess
import threading
import time
from pathlib import Path

import pytest

from bridge.zenoh_conf import EndpointError, TlsFiles, first_locator, open_session

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")


def _ca(folder: Path, name: str) -> tuple[Path, Path]:
    folder.mkdir()
    key, pem = folder / "ca.key", folder / "ca.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
                    "-keyout", str(key), "-out", str(pem), "-days", "2", "-subj", f"/CN={name}"], check=True,
                   capture_output=True)
    return key, pem


def _node(folder: Path, ca_key: Path, ca_pem: Path) -> TlsFiles:
    key, csr, pem, ext = folder / "node.key", folder / "node.csr", folder / "node.pem", folder / "ext.cnf"
    subprocess.run(["openssl", "req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes", "-keyout",
                    str(key), "-out", str(csr), "-subj", "/CN=localhost"], check=True, capture_output=True)
    ext.write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n"
                   "keyUsage=digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n")
    subprocess.run(["openssl", "x509", "-req", "-in", str(csr), "-CA", str(ca_pem), "-CAkey", str(ca_key),
                    "-CAcreateserial", "-out", str(pem), "-days", "2", "-extfile", str(ext)], check=True,
                   capture_output=True)
    return TlsFiles(str(ca_pem), str(pem), str(key))


def test_tls_endpoints_admit_only_peers_with_a_certificate_from_the_missions_ca(tmp_path):
    ca_key, ca_pem = _ca(tmp_path / "ca", "maslam mission CA")
    mission = _node(tmp_path / "ca", ca_key, ca_pem)
    other_key, other_pem = _ca(tmp_path / "other", "someone else's CA")
    stranger = _node(tmp_path / "other", other_key, other_pem)
    got: list[bytes] = []
    lock = threading.Lock()

    def on_sample(sample) -> None:
        with lock:
            got.append(sample.payload.to_bytes())

    with open_session(listen=["tls/127.0.0.1:0"], connect=[], tls=mission) as world:
        locator = first_locator(world)
        assert locator.startswith("tls/")
        sub = world.declare_subscriber("maslam/tls/**", on_sample)
        with open_session(listen=[], connect=[locator], tls=mission) as robot, \
                open_session(listen=[], connect=[locator]) as plain, \
                open_session(listen=[], connect=[locator], tls=stranger) as foreign:
            deadline = time.monotonic() + 10
            while len(list(world.info.peers_zid())) < 1 and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(1.0)  # time for the other two to fail their handshakes
            for session, payload in ((robot, b"robot"), (plain, b"plain"), (foreign, b"foreign")):
                session.put("maslam/tls/x", payload)
            time.sleep(1.0)
            peers = {str(z) for z in world.info.peers_zid()}
            assert str(robot.info.zid()) in peers
            assert str(plain.info.zid()) not in peers and str(foreign.info.zid()) not in peers
        sub.undeclare()
    with lock:
        assert got == [b"robot"]


def test_missing_tls_files_are_a_usage_error(tmp_path):
    with pytest.raises(EndpointError, match="TLS CA certificate"):
        TlsFiles(str(tmp_path / "nope.pem"), str(tmp_path / "c.pem"), str(tmp_path / "k.pem"))
