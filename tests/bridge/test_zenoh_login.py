"""Zenoh's user/password authentication (docs/security.md), from private files: real Zenoh sessions and a real
`maslam router` process. A peer presenting a listed USER:PASSWORD joins and its samples arrive; one with no login, a
wrong password or an unknown user never joins. Bad login files are one located line and exit 2."""

from __future__ import annotations

import signal
import threading
import time
from pathlib import Path

import pytest
import zenoh

from bridge.zenoh_conf import EndpointError, Login, first_locator, open_session
from helpers import maslam, maslam_process


def _private(path: Path, text: str, mode: int = 0o600) -> str:
    path.write_text(text)
    path.chmod(mode)
    return str(path)


@pytest.fixture
def team(tmp_path):
    users = _private(tmp_path / "users.txt", "world:w-secret\nrogue:r-secret\nstorm:s-secret\n")
    logins = {name: _private(tmp_path / f"{name}.login", f"{name}:{pw}\n")
              for name, pw in (("world", "w-secret"), ("rogue", "r-secret"), ("storm", "wrong"),
                               ("mallory", "m-secret"))}
    return users, logins


def _collect(session, key: str) -> tuple[list[bytes], threading.Lock]:
    got: list[bytes] = []
    lock = threading.Lock()

    def on_sample(sample) -> None:
        with lock:
            got.append(sample.payload.to_bytes())

    session.declare_subscriber(key, on_sample)
    return got, lock


def test_only_peers_with_a_listed_user_and_password_join(team):
    users, logins = team
    world_login = Login.from_files(logins["world"], users)
    with open_session(login=world_login) as world:
        locator = first_locator(world)
        got, lock = _collect(world, "maslam/login/**")
        with open_session(listen=[], connect=[locator], login=Login.from_files(logins["rogue"])) as rogue, \
                open_session(listen=[], connect=[locator]) as plain, \
                open_session(listen=[], connect=[locator], login=Login.from_files(logins["storm"])) as wrong, \
                open_session(listen=[], connect=[locator], login=Login.from_files(logins["mallory"])) as stranger:
            deadline = time.monotonic() + 10
            while not list(world.info.peers_zid()) and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(1.0)  # time for the other three to fail their handshakes
            for session, payload in ((rogue, b"rogue"), (plain, b"plain"), (wrong, b"wrong"),
                                     (stranger, b"stranger")):
                session.put("maslam/login/x", payload)
            time.sleep(1.0)
            peers = {str(z) for z in world.info.peers_zid()}
            assert peers == {str(rogue.info.zid())}
    with lock:
        assert got == [b"rogue"]


def test_a_router_started_with_users_routes_only_for_logged_in_clients(team):
    users, logins = team
    proc = maslam_process("router", "--listen", "tcp/127.0.0.1:0", "--login", logins["world"], "--users", users)
    try:
        locator = proc.stdout.readline().strip()
        assert locator.startswith("tcp/127.0.0.1:"), proc.stderr.read() if proc.poll() is not None else locator
        with open_session(listen=[], connect=[locator], mode="client",
                          login=Login.from_files(logins["rogue"])) as listener, \
                open_session(listen=[], connect=[locator], mode="client",
                             login=Login.from_files(logins["rogue"])) as talker:
            got, lock = _collect(listener, "maslam/router/**")
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline:
                talker.put("maslam/router/x", b"team")
                time.sleep(0.1)
                with lock:
                    if got:
                        break
            for login in (None, Login.from_files(logins["storm"]), Login.from_files(logins["mallory"])):
                with pytest.raises(zenoh.ZError, match="Unable to connect"):  # a client must reach its router
                    with open_session(listen=[], connect=[locator], mode="client", login=login) as intruder:
                        intruder.put("maslam/router/x", b"intruder")
            time.sleep(0.5)
        with lock:
            assert set(got) == {b"team"}
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        proc.stdout.close()
        proc.stderr.close()


@pytest.mark.parametrize("text, mode, message", [
    ("rogue:r-secret\n", 0o644, "mode 0644 lets others read it"),
    ("rogue r-secret\n", 0o600, "line 1: expected USER:PASSWORD"),
    ("rogue:\n", 0o600, "line 1: expected USER:PASSWORD"),
    ("rogue:a\nstorm:b\n", 0o600, "2 users, at most 1"),
    ("", 0o600, "no USER:PASSWORD line"),
])
def test_bad_login_files_are_refused_with_one_located_line(tmp_path, text, mode, message):
    login = _private(tmp_path / "bad.login", text, mode)
    with pytest.raises(EndpointError, match=message):
        Login.from_files(login)
    result = maslam("router", "--login", login)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "bad.login" in lines[0], result.stderr


def test_users_file_with_a_blank_line_is_refused_where_zenoh_would_refuse_it_without_a_place(team, tmp_path):
    users = _private(tmp_path / "users.txt", "world:w\n\nrogue:r\n")
    _, logins = team
    with pytest.raises(EndpointError, match=r"users file .*users.txt: line 2: expected USER:PASSWORD"):
        Login.from_files(logins["world"], users)
    result = maslam("robot", "--name", "rogue", "--connect", "tcp/127.0.0.1:7447", "--insecure", "--users", users)
    assert result.returncode == 2 and "--users needs --login" in result.stderr, result.stderr


def test_the_password_is_never_printed():
    assert "secret" not in repr(Login("rogue", "secret"))
