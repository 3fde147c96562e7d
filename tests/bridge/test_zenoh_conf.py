"""Loopback Zenoh configuration: explicit endpoints, no multicast, real port read back, sessions always closed."""

from __future__ import annotations

import json
import time

import pytest
import zenoh

from bridge.zenoh_conf import (
    EndpointError,
    check_endpoint,
    first_locator,
    linked_sessions,
    listening_locators,
    loopback_config,
    open_session,
    unix_socket_dir,
)


def test_config_is_loopback_peer_without_multicast():
    conf = loopback_config()
    assert json.loads(conf.get_json("mode")) == "peer"
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("scouting/delay")) == 0
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(conf.get_json("connect/endpoints")) == []


@pytest.mark.parametrize(
    "bad",
    ["", "tcp", "tcp/", "tcp/127.0.0.1", "tcp/127.0.0.1:99999", "tcp/10.0.0.1:7447", "serial/dev/tty0",
     "tcp/example.com:7447", "unixsock-stream/"],
)
def test_bad_or_remote_endpoints_rejected(bad):
    with pytest.raises(EndpointError, match="endpoint"):
        check_endpoint(bad)


def test_remote_endpoint_needs_explicit_permission():
    assert check_endpoint("tcp/10.0.0.1:7447", allow_remote=True) == "tcp/10.0.0.1:7447"
    assert check_endpoint("tcp/[::1]:7447") == "tcp/[::1]:7447"
    with pytest.raises(EndpointError, match="mode"):
        loopback_config(mode="bridge")


def test_port_zero_is_read_back_and_a_connector_links():
    with open_session() as server:
        (locator,) = listening_locators(server)
        assert locator.startswith("tcp/127.0.0.1:") and not locator.endswith(":0")
        with open_session(listen=[], connect=locator) as client:
            got = []
            sub = server.declare_subscriber("t/**", lambda s: got.append(s.payload.to_bytes()))
            deadline = time.monotonic() + 5
            while not got and time.monotonic() < deadline:
                client.put("t/x", b"ping")
                time.sleep(0.02)
            sub.undeclare()
            assert got and got[0] == b"ping"
    assert server.is_closed() and client.is_closed()


def test_unix_socket_router():
    with unix_socket_dir() as d:
        endpoint = f"unixsock-stream/{d}/r.sock"
        with open_session(listen=endpoint, mode="router") as router:
            assert first_locator(router).startswith("unixsock-stream/")
    assert not d.exists()


def test_open_session_closes_on_error():
    with pytest.raises(RuntimeError, match="boom"), open_session() as s:
        raise RuntimeError("boom")
    assert s.is_closed()


def test_linked_sessions_form_a_full_mesh():
    with linked_sessions(3) as sessions:
        for s in sessions:
            assert len(s.info.peers_zid()) == 2
        got = []
        sub = sessions[2].declare_subscriber("m/**", lambda s: got.append(s.payload.to_bytes()))
        deadline = time.monotonic() + 5
        while not got and time.monotonic() < deadline:  # the subscription's declaration propagates asynchronously
            sessions[1].put("m/x", b"spoke to spoke", congestion_control=zenoh.CongestionControl.BLOCK)
            time.sleep(0.02)
        sub.undeclare()
    assert got[0] == b"spoke to spoke"
    assert all(s.is_closed() for s in sessions)
