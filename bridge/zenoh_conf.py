"""Zenoh session configuration for maslam: loopback, explicit endpoints, no multicast.

Zenoh's default configuration scouts by multicast on every interface and waits 500 ms at open, which would let two
unrelated test runs (or two users on one network) hear each other's robots. Every maslam session is therefore built
here: peer (or router) mode, multicast scouting off, scouting delay 0, explicit listen/connect endpoints, loopback
unless the caller explicitly allows other hosts. Port 0 is the default listener because pre-picking a free port is
racy; the real port is read back through the session's own adminspace.
"""

from __future__ import annotations

import contextlib
import ipaddress
import json
import logging
import shutil
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import zenoh

from bridge.errors import UsageError

log = logging.getLogger(__name__)

DEFAULT_LISTEN = "tcp/127.0.0.1:0"
MODES = ("peer", "router", "client")
# Protocols whose address part is host:port (checked for loopback) and protocols that are local by construction.
_HOST_PORT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
_LOCAL_PROTOCOLS = ("unixsock-stream",)


class EndpointError(UsageError):
    """An endpoint string that is malformed, of an unknown protocol, or not loopback when loopback is required."""


def check_endpoint(endpoint: str, allow_remote: bool = False) -> str:
    """Validate one Zenoh endpoint (`proto/address`), so a typo fails here and not as a silent non-connection."""
    if not isinstance(endpoint, str) or "/" not in endpoint:
        raise EndpointError(f"endpoint {endpoint!r}: expected PROTOCOL/ADDRESS, e.g. {DEFAULT_LISTEN}")
    proto, _, address = endpoint.partition("/")
    address = address.split("#", 1)[0].split("?", 1)[0]  # endpoint metadata / config suffixes
    if proto in _LOCAL_PROTOCOLS:
        if not address:
            raise EndpointError(f"endpoint {endpoint!r}: missing socket path")
        return endpoint
    if proto not in _HOST_PORT_PROTOCOLS:
        known = ", ".join(_HOST_PORT_PROTOCOLS + _LOCAL_PROTOCOLS)
        raise EndpointError(f"endpoint {endpoint!r}: unknown protocol {proto!r} (known: {known})")
    host, sep, port = address.rpartition(":")
    if not sep or not host:
        raise EndpointError(f"endpoint {endpoint!r}: expected HOST:PORT after {proto}/")
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise EndpointError(f"endpoint {endpoint!r}: port {port!r} is not 0..65535")
    if not allow_remote:
        bare = host.strip("[]")
        if bare != "localhost":
            try:
                loopback = ipaddress.ip_address(bare).is_loopback
            except ValueError:
                loopback = False
            if not loopback:
                raise EndpointError(
                    f"endpoint {endpoint!r}: host {host!r} is not loopback (pass allow_remote to use other hosts)"
                )
    return endpoint


def _endpoint_list(value: str | Sequence[str] | None, default: list[str], allow_remote: bool) -> list[str]:
    if value is None:
        return list(default)
    items = [value] if isinstance(value, str) else list(value)
    return [check_endpoint(e, allow_remote) for e in items]


@dataclass(frozen=True)
class TlsFiles:
    """Zenoh's own TLS for `tls/HOST:PORT` endpoints, from PEM files: `ca` signs every peer's certificate, `cert` and
    `key` are this process's (used both to listen and to connect). With `mutual` (the default) a listener also
    demands a certificate from whoever connects, so only holders of a CA-signed certificate join at all; the mission
    key (bridge.auth) still decides whose messages are believed. Why both: TLS keeps traffic between hosts private
    and keeps strangers off the transport; the key covers loopback and unixsock endpoints, which TLS does not."""

    ca: str
    cert: str
    key: str
    mutual: bool = True

    def __post_init__(self) -> None:
        for what, path in (("CA certificate", self.ca), ("certificate", self.cert), ("private key", self.key)):
            if not Path(path).is_file():
                raise EndpointError(f"TLS {what} {path!r}: no such file")

    def apply(self, conf: zenoh.Config) -> None:
        base = "transport/link/tls"
        for key, value in (("root_ca_certificate", self.ca), ("listen_certificate", self.cert),
                           ("listen_private_key", self.key), ("connect_certificate", self.cert),
                           ("connect_private_key", self.key)):
            conf.insert_json5(f"{base}/{key}", json.dumps(str(Path(value).resolve())))
        conf.insert_json5(f"{base}/enable_mtls", "true" if self.mutual else "false")


MAX_USERS = 1024  # lines in a users file: a dictionary of a team's processes, not a user database


def _credentials(path: Path, what: str, max_lines: int) -> list[tuple[str, str]]:
    """`user:password` lines of a private file, each checked, so a typo is one located line and not a silent
    refusal by the peer (Zenoh says nothing to the side it refuses)."""
    from bridge.auth import check_private_file

    st = check_private_file(path, what, EndpointError)
    if st.st_size > 64 * max_lines + 64:
        raise EndpointError(f"{what} {path}: {st.st_size} bytes, too big for {max_lines} user:password lines")
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise EndpointError(f"{what} {path}: not UTF-8 text ({exc})") from None
    pairs = []
    for number, line in enumerate(lines, 1):
        user, sep, password = line.partition(":")  # no comments or blank lines: Zenoh refuses the file
        if not sep or not user or not password or any(c.isspace() for c in user):
            raise EndpointError(f"{what} {path}: line {number}: expected USER:PASSWORD (a user without spaces)")
        pairs.append((user, password))
    if not pairs:
        raise EndpointError(f"{what} {path}: no USER:PASSWORD line")
    if len(pairs) > max_lines:
        raise EndpointError(f"{what} {path}: {len(pairs)} users, at most {max_lines}")
    return pairs


@dataclass(frozen=True)
class Login:
    """Zenoh's user/password authentication, from private files (mode 600). `login` holds this process's one
    `USER:PASSWORD` line, presented to every peer or router it connects to. `users`, for a process others connect
    to (the world, a router), lists the `USER:PASSWORD` lines it admits; a peer that presents none of them is refused
    at the handshake, before any message. Why beside the mission key and TLS: it keeps a stranger's session off a
    router that is reachable from a network, without a certificate authority; like the key, anyone who can read the
    file can use it, so the files are refused when group or others may read them."""

    user: str
    password: str
    users: str | None = None

    def __repr__(self) -> str:  # never print the password (logs, tracebacks)
        return f"Login(user={self.user!r}, users={self.users!r})"

    @classmethod
    def from_files(cls, login: str | None, users: str | None = None) -> Login:
        if login is None:
            raise EndpointError("--users needs --login: a process that admits users also presents its own")
        [(user, password)] = _credentials(Path(login), "login file", 1)
        if users is not None:
            _credentials(Path(users), "users file", MAX_USERS)
            users = str(Path(users).resolve())
        return cls(user, password, users)

    def apply(self, conf: zenoh.Config) -> None:
        base = "transport/auth/usrpwd"
        conf.insert_json5(f"{base}/user", json.dumps(self.user))
        conf.insert_json5(f"{base}/password", json.dumps(self.password))
        if self.users is not None:
            conf.insert_json5(f"{base}/dictionary_file", json.dumps(self.users))


def loopback_config(
    listen: str | Sequence[str] | None = None,
    connect: str | Sequence[str] | None = None,
    mode: str = "peer",
    allow_remote: bool = False,
    lease_ms: int | None = None,
    tls: TlsFiles | None = None,
    login: Login | None = None,
) -> zenoh.Config:
    """A Zenoh config with explicit endpoints and no scouting.

    `listen=None` listens on `tcp/127.0.0.1:0` (an OS-chosen port, see `listening_locators`); `listen=[]` does not
    listen at all (a pure connector). `connect` endpoints are dialled at open and retried by Zenoh if absent.
    `lease_ms` is how long others wait before declaring this session dead when it goes silent (frozen, cable cut);
    Zenoh's default is 10 s. A killed process is noticed at once whatever the lease (its sockets close).
    """
    if mode not in MODES:
        raise EndpointError(f"mode {mode!r}: expected one of {', '.join(MODES)}")
    listen_list = _endpoint_list(listen, [DEFAULT_LISTEN], allow_remote)
    connect_list = _endpoint_list(connect, [], allow_remote)
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("listen/endpoints", json.dumps(listen_list))
    conf.insert_json5("connect/endpoints", json.dumps(connect_list))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "true")
    conf.insert_json5("scouting/delay", "0")
    conf.insert_json5("adminspace/enabled", "true")
    if lease_ms is not None:
        if not isinstance(lease_ms, int) or lease_ms < 100:
            raise EndpointError(f"lease_ms {lease_ms!r}: expected an integer >= 100")
        conf.insert_json5("transport/link/tx/lease", str(lease_ms))
    if tls is not None:
        tls.apply(conf)
    if login is not None:
        login.apply(conf)
    return conf


def listening_locators(session: zenoh.Session) -> list[str]:
    """The endpoints this session really listens on (port 0 resolved), from its adminspace."""
    zid = str(session.info.zid())
    for reply in session.get(f"@/{zid}/*", timeout=2.0):
        if reply.ok is None:
            continue
        key = str(reply.ok.key_expr)
        if key.rsplit("/", 1)[-1] not in MODES:
            continue
        try:
            info = json.loads(reply.ok.payload.to_bytes())
        except (ValueError, UnicodeDecodeError) as exc:  # pragma: no cover - zenoh's own output
            raise RuntimeError(f"adminspace {key}: unreadable JSON ({exc})") from exc
        return [str(x) for x in info.get("locators", [])]
    raise RuntimeError(f"session {zid}: no adminspace entry (was it opened with loopback_config?)")


def first_locator(session: zenoh.Session) -> str:
    """The first listening locator: what another process passes as its `connect` endpoint."""
    locators = listening_locators(session)
    if not locators:
        raise RuntimeError("session listens on no endpoint (opened with listen=[]?)")
    return locators[0]


@contextlib.contextmanager
def unix_socket_dir() -> Iterator[Path]:
    """A private temp directory for `unixsock-stream/...` endpoints, removed afterwards."""
    path = Path(tempfile.mkdtemp(prefix="maslam-zenoh-"))
    try:
        yield path
    finally:
        shutil.rmtree(path, ignore_errors=True)


@contextlib.contextmanager
def open_session(
    listen: str | Sequence[str] | None = None,
    connect: str | Sequence[str] | None = None,
    mode: str = "peer",
    allow_remote: bool = False,
    lease_ms: int | None = None,
    tls: TlsFiles | None = None,
    login: Login | None = None,
) -> Iterator[zenoh.Session]:
    """Open a session with `loopback_config` and always close it: an unclosed session hangs interpreter exit."""
    session = zenoh.open(loopback_config(listen, connect, mode, allow_remote, lease_ms, tls, login))
    try:
        yield session
    finally:
        session.close()
        log.debug("zenoh session closed")


def _neighbours(session: zenoh.Session) -> set[str]:
    return {str(z) for z in session.info.peers_zid()} | {str(z) for z in session.info.routers_zid()}


def wait_linked(sessions: Sequence[zenoh.Session], timeout_s: float = 5.0) -> None:
    """Block until every session sees every other one directly: Zenoh peers connect in the background (gossip
    completes the mesh), and a peer does not forward between two others, so a half-built mesh loses messages."""
    zids = [str(s.info.zid()) for s in sessions]
    deadline = time.monotonic() + timeout_s
    while True:
        missing = [(zids[i], set(zids) - {zids[i]} - _neighbours(s)) for i, s in enumerate(sessions)]
        missing = [(z, m) for z, m in missing if m]
        if not missing:
            return
        if time.monotonic() > deadline:
            raise TimeoutError(f"zenoh sessions not linked after {timeout_s} s: {missing[0][0]} misses {missing[0][1]}")
        time.sleep(0.005)


@contextlib.contextmanager
def linked_sessions(count: int, listen: str | None = None) -> Iterator[list[zenoh.Session]]:
    """`count` loopback peer sessions in a star around the first one, linked before use, all closed afterwards.

    This is how one process hosts several robots' radios on separate sessions (as separate processes would).
    """
    if count < 1:
        raise ValueError(f"linked_sessions: count must be >= 1, got {count}")
    with contextlib.ExitStack() as stack:
        hub = stack.enter_context(open_session(listen=listen))
        locator = first_locator(hub)
        sessions = [hub] + [stack.enter_context(open_session(connect=locator)) for _ in range(count - 1)]
        wait_linked(sessions)
        yield sessions
