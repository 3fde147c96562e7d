"""Message authentication for the team radio and the world link: a truncated HMAC-SHA256 and a replay window.

Why: Zenoh carries our frames with CRCs but no authentication, so any process that could reach a mission's
endpoint could speak as a robot (landmarks into a teammate's map), as a robot to the world (a forged REPORT) or as
the world to a robot (an END). Every message is therefore sealed under a per-mission key with a per-sender
counter, and a receiver drops (and counts) what is not sealed under its key, does not verify, or repeats a
counter it has already accepted. The traffic stays readable: the threat is forgery, not sniffing (docs/security.md).

Trailer appended to a message (big endian, 28 bytes):

    key id (4: the first bytes of SHA-256("maslam key id" | key)) | counter u64 | tag (16: HMAC-SHA256, truncated)

The tag covers a context (the Zenoh key or the radio realm: a message cannot be moved to another destination or
mission), the key id, the counter and the message. The key id is not secret; it lets a receiver tell "sealed under
another mission's key" from "forged under ours", which are different mistakes to report.

The counter starts from the wall clock in nanoseconds and never goes back within one sealer, so a sender that
restarts (a rebooted phone, a new `maslam robot` with the same name) is still ahead of what its receivers have
seen. It changes bytes on the wire only: no mission logic reads it, so a seeded run stays reproducible whatever the
key and the counters are. Keys come from `secrets`, never from the seeded streams.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import os
import secrets
import stat
import struct
import threading
import time
from collections.abc import Callable, Hashable
from dataclasses import asdict, dataclass
from pathlib import Path

from bridge.errors import UsageError

log = logging.getLogger(__name__)

__all__ = ["AuthCounters", "Authenticator", "KEY_BYTES", "KeyFileError", "MissionKey", "ReplayWindow", "TRAILER_BYTES"]

KEY_BYTES = 32
KEY_ID_BYTES = 4
TAG_BYTES = 16
_TRAILER = struct.Struct(">4sQ16s")
TRAILER_BYTES = _TRAILER.size
WINDOW = 64  # counters accepted behind the highest one (reordering), like IPsec's default
MAX_CONTEXT = 0xFFFF


class KeyFileError(UsageError):
    """A key file that is missing, readable by others, or not a key."""


def check_private_file(path: Path, what: str, error: type[UsageError] = UsageError) -> os.stat_result:
    """Refuse a secret file (a key, a password) that group or others may read or write, as ssh does with a private
    key: a secret others can read authenticates nothing. Returns its stat for further checks."""
    try:
        st = path.stat()
    except OSError as exc:
        raise error(f"{what} {path}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{what} {path}: not a regular file")
    if st.st_mode & 0o077:
        raise error(f"{what} {path}: mode {stat.S_IMODE(st.st_mode):04o} lets others read it; run chmod 600 {path}")
    return st


def _key_id(key: bytes) -> bytes:
    return hashlib.sha256(b"maslam key id" + key).digest()[:KEY_ID_BYTES]


@dataclass(frozen=True)
class MissionKey:
    """One mission's shared secret (every robot and the world hold it: a group key, see docs/security.md)."""

    secret: bytes

    def __post_init__(self) -> None:
        if not isinstance(self.secret, bytes) or len(self.secret) != KEY_BYTES:
            raise ValueError(f"a mission key is {KEY_BYTES} bytes")

    def __repr__(self) -> str:  # never print the secret (logs, tracebacks)
        return f"MissionKey(id={self.key_id.hex()})"

    @property
    def key_id(self) -> bytes:
        return _key_id(self.secret)

    @classmethod
    def generate(cls) -> MissionKey:
        return cls(secrets.token_bytes(KEY_BYTES))

    @classmethod
    def from_file(cls, path: str | os.PathLike) -> MissionKey:
        """A key file: 64 hex digits on one line. Refused if group or others may read or write it (like ssh does
        with a private key): a key others can read authenticates nothing."""
        p = Path(path)
        st = check_private_file(p, "key file", KeyFileError)
        if st.st_size > 1024:
            raise KeyFileError(f"key file {p}: {st.st_size} bytes, a key file is one line of {2 * KEY_BYTES} hex "
                               "digits")
        try:
            text = p.read_text(encoding="ascii").strip()
            secret = bytes.fromhex(text)
        except (OSError, UnicodeDecodeError, ValueError):
            raise KeyFileError(f"key file {p}: line 1: expected {2 * KEY_BYTES} hex digits") from None
        if len(secret) != KEY_BYTES:
            raise KeyFileError(f"key file {p}: line 1: {len(secret)} bytes, expected {KEY_BYTES} "
                               f"({2 * KEY_BYTES} hex digits)")
        return cls(secret)

    def write(self, path: str | os.PathLike) -> Path:
        """Create `path` (mode 0600, never overwriting) holding this key."""
        p = Path(path)
        try:
            fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except OSError as exc:
            raise KeyFileError(f"key file {p}: {exc.strerror or exc}") from None
        with os.fdopen(fd, "w", encoding="ascii") as fh:
            fh.write(self.secret.hex() + "\n")
        return p


@dataclass
class AuthCounters:
    """What arrived and why it was not used. All but `accepted` are dropped messages."""

    accepted: int = 0
    unsigned: int = 0  # too short to carry a trailer
    wrong_key: int = 0  # sealed under another key (another mission, an old key file)
    forged: int = 0  # our key id, but the tag does not verify (altered, or made up by someone without the key)
    replayed: int = 0  # a valid message whose counter was already accepted, or is too far behind

    @property
    def dropped(self) -> int:
        return self.unsigned + self.wrong_key + self.forged + self.replayed

    def as_dict(self) -> dict[str, int]:
        return {**asdict(self), "dropped": self.dropped}


class ReplayWindow:
    """Accepts each counter at most once: anything above the highest seen, or within `WINDOW` behind it and not
    seen yet (a bitmap, as in IPsec and DTLS). Only called for messages whose tag verified, so an attacker without
    the key cannot move it."""

    __slots__ = ("highest", "_mask")

    def __init__(self) -> None:
        self.highest = -1
        self._mask = 0  # bit i: highest - i accepted

    def accept(self, counter: int) -> bool:
        if counter > self.highest:
            shift = counter - self.highest
            self._mask = ((self._mask << shift) | 1) & ((1 << WINDOW) - 1) if shift < WINDOW else 1
            self.highest = counter
            return True
        behind = self.highest - counter
        if behind >= WINDOW or self._mask >> behind & 1:
            return False
        self._mask |= 1 << behind
        return True


class Authenticator:
    """One endpoint's sealer (its own counter) and opener (a replay window per sender). Thread-safe: Zenoh calls
    `open` from its own threads."""

    def __init__(self, key: MissionKey, max_senders: int = 4096) -> None:
        self.key = key
        self._secret = key.secret
        self._key_id = key.key_id
        self._counter = 0
        self._windows: dict[Hashable, ReplayWindow] = {}
        self._max_senders = max_senders
        self._lock = threading.Lock()
        self.counters = AuthCounters()
        self.last_drop: str | None = None

    def _tag(self, context: bytes, key_id: bytes, counter: int, message: bytes) -> bytes:
        if len(context) > MAX_CONTEXT:
            raise ValueError(f"context of {len(context)} bytes")
        head = struct.pack(">H", len(context)) + context + key_id + struct.pack(">Q", counter)
        return hmac.digest(self._secret, head + message, "sha256")[:TAG_BYTES]

    def seal(self, message: bytes, context: bytes = b"") -> bytes:
        """`message` + its trailer."""
        with self._lock:
            self._counter = max(self._counter + 1, time.time_ns())
            counter = self._counter
        message = bytes(message)
        return message + _TRAILER.pack(self._key_id, counter, self._tag(context, self._key_id, counter, message))

    def open(self, data: bytes, sender: Hashable | Callable[[bytes], Hashable], context: bytes = b"") -> bytes | None:
        """The message inside `data`, or None (counted) if it is unsigned, under another key, forged or replayed.
        `sender` names whose counter this is (or derives it from the verified message, e.g. an envelope's source
        address): counters are per sender."""
        data = bytes(data)
        if len(data) < TRAILER_BYTES:
            return self._drop("unsigned", f"{len(data)} bytes, no room for a {TRAILER_BYTES}-byte trailer")
        message, trailer = data[:-TRAILER_BYTES], data[-TRAILER_BYTES:]
        key_id, counter, tag = _TRAILER.unpack(trailer)
        if key_id != self._key_id:
            return self._drop("wrong_key", f"sealed under key {key_id.hex()}, ours is {self._key_id.hex()}")
        if not hmac.compare_digest(tag, self._tag(context, key_id, counter, message)):
            return self._drop("forged", "tag does not verify")
        who = sender(message) if callable(sender) else sender
        with self._lock:
            window = self._windows.get(who)
            if window is None:
                if len(self._windows) >= self._max_senders:  # bounded: forget the oldest sender
                    self._windows.pop(next(iter(self._windows)))
                window = self._windows[who] = ReplayWindow()
            fresh = window.accept(counter)
            if fresh:
                self.counters.accepted += 1
        if not fresh:
            return self._drop("replayed", f"counter {counter} from {who!r} already seen or too old")
        return message

    def _drop(self, reason: str, detail: str) -> None:
        with self._lock:
            setattr(self.counters, reason, getattr(self.counters, reason) + 1)
        self.last_drop = f"{reason}: {detail}"
        log.info("dropped a message (%s)", self.last_drop)
        return None


def seal_or_pass(auth: Authenticator | None, message: bytes, context: bytes = b"") -> bytes:
    """`--insecure` is `auth` None: the message goes as it is."""
    return message if auth is None else auth.seal(message, context)
