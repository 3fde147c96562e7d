"""An emulated Bluetooth phone radio: L2CAP channels between devices, carried by real Zenoh sessions.

Each device owns three Zenoh entities: a liveliness token (its presence, like being discoverable), a liveliness
subscriber (who else is around) and a subscriber on its own inbox key. Every radio frame is a real L2CAP frame in an
envelope put on the destination's inbox key. The device owns no thread: Zenoh callbacks only file what arrived, and
everything else happens on the caller's thread, from the virtual clock's events or from `poll()`.

Time. With a `VirtualClock` all devices of a run must share that clock (one process): the sender computes the
shaped delivery time, puts the frame on Zenoh at once, and schedules the receiver's release at the delivery time;
at that instant the receiver takes the frame with that sequence number from its inbox, waiting (bounded) if the
physical message is still in flight. Presence changes are released the same way. So the outcome depends only on
the seed, never on thread timing. Without a clock, timestamps are wall time and the receiver releases a frame at
arrival + the sender's shaped delay, when the application polls.
"""

from __future__ import annotations

import itertools
import logging
import re
import threading
import time
import weakref
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import zenoh

from ..auth import Authenticator
from . import constants as c
from . import frames as f
from .channel import (
    Channel,
    Event,
    L2capCounters,
    L2capError,
    Listener,
    PeerFound,
    PeerLost,
    SduReceived,
    VirtualSyncError,
    validate_mtu,
    validate_psm,
)
from .link_model import LinkModel
from .signalling import ChannelSignalling
from .timeline import Timeline, VirtualTimeline, WallTimeline

log = logging.getLogger(__name__)

DistanceFn = Callable[[str, str], float]
# How long a virtual-time receiver waits for a frame its sender has already published to arrive through Zenoh.
# The frame is on its way between two sessions of one run; only a misconfigured run (sessions not linked) never
# delivers it. On a host loaded twenty-fold, 2 s was exceeded and a whole experiment sweep died on one run.
RELEASE_TIMEOUT_S = 30.0
VIRTUAL_PRESENCE_LOSS_US = 50_000  # virtual-time delay between a device closing and peers noticing (liveliness)
WALL_PRESENCE_GRACE_US = 20_000  # wall time: how long a liveliness loss waits for the leaver's last frames
_NAME_RE = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")
_REALM_RE = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")

# clock -> {(realm, bdaddr): device}: how a sender in virtual time finds the receiver to schedule a release on.
_VIRTUAL_NETWORKS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
# clock -> sequence counter: in virtual time a frame's number is unique in the run, so a device re-created with the
# same address (a rebooted phone) can never have its frames taken for its predecessor's.
_VIRTUAL_SEQUENCES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
# clock -> {(realm, bdaddr)} of every device ever on that clock: their frames and presence are released by clock
# events; anything else heard on Zenoh comes from another process and is released when the app polls.
_VIRTUAL_LOCALS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


@dataclass
class _AclLink:
    peer: str
    state: str  # "paging" | "up"
    started_us: int
    last_heard_us: int = 0
    last_delivery_us: int = 0
    timer: object | None = None
    waiting: list[Channel] = field(default_factory=list)  # channels waiting for the page to finish
    held: deque = field(default_factory=deque)  # frames sent while out of range, in order


# --- the device


class BluetoothDevice(ChannelSignalling):
    """A phone's Bluetooth radio. Create one per phone; `close()` it (peers then see it leave)."""

    def __init__(
        self,
        name: str,
        bdaddr: str,
        session: zenoh.Session,
        clock=None,
        link_model: LinkModel | None = None,
        distance_m: DistanceFn | None = None,
        seed: int = 0,
        realm: str = "default",
        release_timeout_s: float = RELEASE_TIMEOUT_S,
        auth: Authenticator | None = None,
        windowed=None,
    ) -> None:
        if not isinstance(name, str) or not _NAME_RE.match(name):
            raise L2capError(c.KErrArgument, f"device name {name!r}: use 1-64 of A-Z a-z 0-9 _ . -")
        if not isinstance(realm, str) or not _REALM_RE.match(realm):
            raise L2capError(c.KErrArgument, f"realm {realm!r}: use 1-64 of A-Z a-z 0-9 _ -")
        try:
            self.addr = f.normalize_bdaddr(bdaddr)
        except ValueError as exc:
            raise L2capError(c.KErrArgument, str(exc)) from None
        self.name = name
        self.realm = realm
        self.session = session
        self.model = link_model or LinkModel()
        self.distance_m = distance_m
        self.rng = np.random.default_rng(seed)
        self.counters = L2capCounters()
        self.release_timeout_s = release_timeout_s
        # The mission key (bridge.auth): every envelope is sealed, and one that does not open is dropped before it
        # can take a frame's place in the inbox. It models the Bluetooth link layer's own authentication: the
        # trailer is on the envelope, not in the L2CAP frame, so MTUs, air time and traffic counts do not change.
        self.auth = auth
        self._auth_context = f"maslam/bt/{realm}".encode()
        self.timeline: Timeline = VirtualTimeline(clock) if clock is not None else WallTimeline()
        self.closed = False
        self._prefix = f"maslam/bt/{realm}"
        self._events: list[Event] = []
        self._listeners: dict[int, Listener] = {}
        self._channels: dict[int, Channel] = {}  # local cid -> channel
        self._acl: dict[str, _AclLink] = {}
        self._peers: dict[str, str] = {}  # addr -> name, as released to this device
        self._tx_seq: dict[str, int] = {}
        self._last_release_us: dict[str, int] = {}
        self._pending: dict[int, tuple[Channel, object]] = {}  # signalling identifier -> (channel, timer)
        self._next_cid = c.FIRST_DYNAMIC_CID
        self._idents = itertools.cycle(range(1, 256))
        self._radio_busy_until = 0
        self.air_time_us = 0  # radio air time spent, baseband retransmissions included
        self.air_time_nominal_us = 0  # what the same frames take when no packet is lost
        # Shared with Zenoh callback threads:
        self._cond = threading.Condition()
        self._inbox: dict[tuple[str, int], f.Envelope] = {}
        self._physical_present: dict[str, str] = {}
        # Wall time: arrivals in arrival order, ("frame", arrived_ns, envelope) or ("presence", addr, name, present).
        self._arrivals: deque[tuple] = deque()
        self._last_scheduled_us: dict[str, int] = {}  # virtual: latest release scheduled at each peer

        self._network: dict | None = None
        self._locals: set = set()
        # A lockstep run (bridge.l2cap.windowed.WindowedNetwork): the team's frames and presence are released by
        # the window exchange, whichever process the peer runs in, so the run does not depend on who runs where.
        self._windowed = windowed
        if windowed is not None:
            if clock is None:
                raise L2capError(c.KErrArgument, "a windowed (lockstep) device needs the run's virtual clock")
            self._sequence = itertools.count()
            self._locals = windowed.team
        elif clock is not None:
            self._network = _VIRTUAL_NETWORKS.setdefault(clock, {})
            self._sequence = _VIRTUAL_SEQUENCES.setdefault(clock, itertools.count())
            self._locals = _VIRTUAL_LOCALS.setdefault(clock, set())
            if (realm, self.addr) in self._network:
                raise L2capError(c.KErrInUse, f"Bluetooth address {self.addr} already exists in this run")
            self._locals.add((realm, self.addr))  # before its token exists, so no peer takes it for a remote one
        hexaddr = self.addr.replace(":", "")
        self._rx_sub = session.declare_subscriber(f"{self._prefix}/rx/{hexaddr}", self._on_sample)
        self._live_sub = session.liveliness().declare_subscriber(
            f"{self._prefix}/dev/**", self._on_liveliness, history=True
        )
        self._token = session.liveliness().declare_token(f"{self._prefix}/dev/{hexaddr}/{name}")
        if self._windowed is not None:
            self._windowed.appeared(self)
        elif self._network is not None:
            now = self.timeline.now_us()
            for other in self._network.values():
                if other.realm == realm:
                    self.timeline.call_at(now, lambda o=other: o._release_presence(self.addr, self.name, True))
                    self.timeline.call_at(now, lambda o=other: self._release_presence(o.addr, o.name, True))
            self._network[(realm, self.addr)] = self
        log.debug("device %s %s up (%s time)", name, self.addr, "virtual" if clock is not None else "wall")

    # --- public API

    def now_us(self) -> int:
        return self.timeline.now_us()

    @property
    def peers(self) -> dict[str, str]:
        """Devices this one currently knows to be present: address -> name."""
        return dict(self._peers)

    @property
    def channels(self) -> list[Channel]:
        return [ch for ch in self._channels.values() if ch.state != "closed"]

    def listen(self, psm: int, mtu: int = c.DEFAULT_MTU) -> Listener:
        """Accept incoming connections on `psm`; each appears as a `Connected` event with `channel.incoming`."""
        self._check_open()
        validate_psm(psm)
        validate_mtu(mtu)
        if psm in self._listeners:
            raise L2capError(c.KErrInUse, f"PSM 0x{psm:04X} is already bound on {self.addr}")
        listener = Listener(self, psm, mtu)
        self._listeners[psm] = listener
        return listener

    def connect(self, bdaddr: str, psm: int, mtu: int = c.DEFAULT_MTU) -> Channel:
        """Open a channel to (bdaddr, psm): pages first if there is no ACL link; completes with an event."""
        self._check_open()
        try:
            peer = f.normalize_bdaddr(bdaddr)
        except ValueError as exc:
            raise L2capError(c.KErrArgument, str(exc)) from None
        if peer == self.addr:
            raise L2capError(c.KErrArgument, f"{self.addr} cannot connect to itself")
        validate_psm(psm)
        validate_mtu(mtu)
        ch = Channel(self, peer, psm, self._alloc_cid(), mtu, incoming=False)
        self._channels[ch.local_cid] = ch
        acl = self._acl.get(peer)
        if acl is not None and acl.state == "up":
            self._start_connection(ch)
        elif acl is not None:
            acl.waiting.append(ch)
        else:
            now = self.now_us()
            acl = _AclLink(peer, "paging", started_us=now)
            acl.waiting.append(ch)
            self._acl[peer] = acl
            delay = self.model.paging_delay_us(self.rng)
            acl.timer = self.timeline.call_at(now + delay, lambda: self._page_attempt(acl))
        return ch

    def poll(self) -> list[Event]:
        """Everything that happened since the last poll, in time order. In wall time this also runs the timers."""
        if not self.closed:
            self._pump_arrivals()
        if not self._events:  # polled every tick, mostly with nothing: an empty list, as the swap would give
            return []
        events, self._events = self._events, []
        return events

    def close(self) -> None:
        """Switch the radio off: close channels (peers get KErrL2PeerDisconnected), withdraw presence."""
        if self.closed:
            return
        for ch in list(self._channels.values()):
            if ch.state != "closed":
                self._close_channel(ch)
        for acl in self._acl.values():
            if acl.timer is not None:
                acl.timer.cancel()
        for _ch, timer in self._pending.values():
            timer.cancel()
        self._pending.clear()
        self.closed = True
        for entity in (self._token, self._live_sub, self._rx_sub):
            try:
                entity.undeclare()
            except zenoh.ZError as exc:  # the session was closed first: nothing left to undeclare
                log.debug("undeclare on %s: %s", self.addr, exc)
        if self._windowed is not None:
            self._windowed.left(self, self.now_us() + VIRTUAL_PRESENCE_LOSS_US, dict(self._last_scheduled_us))
        elif self._network is not None:
            self._network.pop((self.realm, self.addr), None)
            for other in list(self._network.values()):
                if other.realm == self.realm:
                    at = max(self.now_us() + VIRTUAL_PRESENCE_LOSS_US, self._last_scheduled_us.get(other.addr, 0))
                    self.timeline.call_at(at, lambda o=other: o._release_presence(self.addr, self.name, False))

    def __enter__(self) -> BluetoothDevice:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- Zenoh callbacks (Zenoh threads: file and return, never call Zenoh)

    def _open(self, data: bytes) -> bytes | None:
        """The envelope inside a sealed sample, or None (counted by `auth`) if unsigned, forged or replayed."""
        if self.auth is None:
            return data
        return self.auth.open(data, lambda m: bytes(m[4:10]), self._auth_context)  # per sender: the src address

    def _on_sample(self, sample: zenoh.Sample) -> None:
        arrived_ns = time.monotonic_ns()
        data = self._open(sample.payload.to_bytes())
        if data is None:
            return
        try:
            env = f.Envelope.decode(data)
        except f.FrameError as exc:
            with self._cond:
                self.counters.malformed_envelopes += 1
            log.warning("%s: dropped a malformed envelope: %s", self.addr, exc)
            return
        with self._cond:
            if env.dst != self.addr:
                self.counters.wrong_destination += 1
                return
            if (self.realm, env.src) in self._locals:
                self._inbox[(env.src, env.seq)] = env
                self._cond.notify_all()
            else:
                self._arrivals.append(("frame", arrived_ns, env))

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        parts = str(sample.key_expr).split("/")
        if len(parts) < 6:
            return
        try:
            addr = f.normalize_bdaddr(parts[4])
        except ValueError:
            return
        name = parts[5]
        if addr == self.addr:
            return
        present = sample.kind == zenoh.SampleKind.PUT
        with self._cond:
            if present:
                self._physical_present[addr] = name
            else:
                self._physical_present.pop(addr, None)
            if (self.realm, addr) not in self._locals:
                self._arrivals.append(("presence", addr, name, present))
            self._cond.notify_all()

    # --- releases: where physical arrivals become events

    def _wait_for(self, predicate: Callable[[], bool], what: str) -> None:
        with self._cond:
            if not self._cond.wait_for(predicate, timeout=self.release_timeout_s):
                raise VirtualSyncError(
                    f"{self.name} {self.addr}: {what} did not arrive through Zenoh within {self.release_timeout_s} s "
                    f"(are all sessions of this run connected to each other?)"
                )

    def _release_presence(self, addr: str, name: str, present: bool) -> None:
        """Virtual time: a presence change due now; wait until the liveliness sample physically arrived."""
        if self.closed:
            return
        self._wait_for(lambda: (addr in self._physical_present) == present,
                       f"liveliness {'appearance' if present else 'loss'} of {addr}")
        self._apply_presence(addr, name, present)

    def _release(self, src: str, seq: int) -> None:
        """Virtual time: frame `seq` from `src` is due now; take it from the inbox (waiting if still in flight)."""
        if self.closed:
            return
        key = (src, seq)
        self._wait_for(lambda: key in self._inbox, f"frame {seq} from {src}")
        with self._cond:
            env = self._inbox.pop(key)
        self._handle_envelope(env)

    def _pump_arrivals(self) -> None:
        """Release what other processes sent: at arrival (wall) or now (virtual) + the sender's shaped delay."""
        if not self._arrivals:  # polled every tick, mostly with nothing there: no lock (as if looked a moment ago)
            self.timeline.run_due()
            return
        with self._cond:
            arrivals = list(self._arrivals)
            self._arrivals.clear()
        for item in arrivals:
            if item[0] == "frame":
                _kind, arrived_ns, env = item
                if isinstance(self.timeline, WallTimeline):
                    at = self.timeline.from_monotonic_ns(arrived_ns) + env.delay_us
                else:
                    at = self.now_us() + env.delay_us
                at = max(at, self._last_release_us.get(env.src, 0))  # a link delivers in order
                self._last_release_us[env.src] = at
                self.timeline.call_at(at, lambda env=env: self._handle_envelope(env))
            else:
                _kind, addr, name, present = item
                if present:
                    self._apply_presence(addr, name, True)
                else:
                    self._wall_loss(addr, name, self.now_us() + WALL_PRESENCE_GRACE_US)
        self.timeline.run_due()

    def _wall_loss(self, addr: str, name: str, not_before_us: int) -> None:
        """A leaver's last frames (its disconnection requests) may still be in flight or in the shaper when its
        liveliness ends (Zenoh sends declarations ahead of data): report it gone only after they are delivered."""
        at = max(not_before_us, self._last_release_us.get(addr, 0))

        def fire() -> None:
            if addr in self._physical_present:
                return  # it came back
            if self._last_release_us.get(addr, 0) > self.now_us():
                self._wall_loss(addr, name, self.now_us())
            else:
                self._apply_presence(addr, name, False)

        self.timeline.call_at(at, fire)

    def _apply_presence(self, addr: str, name: str, present: bool) -> None:
        if present:
            if addr not in self._peers:
                self._peers[addr] = name
                self._emit(PeerFound(self.now_us(), addr, name))
        elif addr in self._peers:
            del self._peers[addr]
            acl = self._acl.get(addr)
            if acl is not None and acl.state == "up":
                self._link_lost(addr, c.KErrHCILinkDisconnection, notify=False)
            self._emit(PeerLost(self.now_us(), addr))

    def _emit(self, event: Event) -> None:
        self._events.append(event)

    # --- transmit path

    def _distance(self, peer: str) -> float:
        return 0.0 if self.distance_m is None else float(self.distance_m(self.addr, peer))

    def _put(self, peer: str, kind: int, body: bytes, delay_us: int) -> None:
        if self.closed and kind != f.KIND_RADIO:
            return
        if self._network is not None or self._windowed is not None:
            seq = next(self._sequence) & 0xFFFFFFFF
        else:
            seq = self._tx_seq.get(peer, 0)
            self._tx_seq[peer] = (seq + 1) & 0xFFFFFFFF
        env = f.Envelope(kind, self.addr, peer, seq, delay_us, body)
        data = env.encode() if self.auth is None else self.auth.seal(env.encode(), self._auth_context)
        self.session.put(
            f"{self._prefix}/rx/{peer.replace(':', '')}", data, congestion_control=zenoh.CongestionControl.BLOCK
        )
        if self._windowed is not None:
            at = max(self.now_us() + delay_us, self._windowed.earliest_us(self.now_us()))
            self._last_scheduled_us[peer] = max(at, self._last_scheduled_us.get(peer, 0))
            self._windowed.sent(self, peer, seq, at)
        elif self._network is not None:
            target = self._network.get((self.realm, peer))
            if target is not None:
                at = self.now_us() + delay_us
                self._last_scheduled_us[peer] = max(at, self._last_scheduled_us.get(peer, 0))
                self.timeline.call_at(at, lambda: target._release(self.addr, seq))

    def _transmit(self, peer: str, frame: bytes) -> None:
        """Send one L2CAP frame over the ACL link: air time, retransmissions, latency; held if out of range."""
        acl = self._acl.get(peer)
        if acl is None or acl.state != "up" or peer not in self._peers:
            self.counters.sent_to_absent_peer += 1
            return
        distance = self._distance(peer)
        if not self.model.in_range(distance) or acl.held:
            acl.held.append(frame)
            self.counters.frames_held_out_of_range += 1
            return
        now = self.now_us()
        acl.last_heard_us = now
        start = max(now, self._radio_busy_until)
        end = start + self.model.air_time_us(len(frame), self.model.packet_loss(distance), self.rng)
        self._radio_busy_until = end
        # For fault reports: air time used against what the frame needs with no loss (no random draw at loss 0).
        self.air_time_us += end - start
        self.air_time_nominal_us += self.model.air_time_us(len(frame), 0.0, self.rng)
        deliver = end + self.model.host_latency_us + self.model.extra_latency_us(distance) + self.model.jitter(self.rng)
        deliver = max(deliver, acl.last_delivery_us)
        acl.last_delivery_us = deliver
        self._put(peer, f.KIND_RADIO, frame, deliver - now)

    def _send_sdu(self, ch: Channel, data: bytes) -> None:
        data = bytes(data)
        if ch.state == "closed":
            raise L2capError(c.KErrDisconnected, f"{ch!r}: channel is closed")
        if ch.state != "open" or ch.outgoing_mtu is None or ch.remote_cid is None:
            raise L2capError(c.KErrNotReady, f"{ch!r}: channel is not open yet")
        if len(data) > ch.outgoing_mtu:
            raise L2capError(c.KErrTooBig, f"SDU of {len(data)} bytes exceeds the peer's MTU {ch.outgoing_mtu}")
        self.counters.sdus_sent += 1
        self._transmit(ch.peer, f.basic_frame(ch.remote_cid, data))

    # --- link management

    def _check_open(self) -> None:
        if self.closed:
            raise L2capError(c.KErrNotReady, f"device {self.addr} is closed")

    def _alloc_cid(self) -> int:
        for _ in range(c.LAST_DYNAMIC_CID - c.FIRST_DYNAMIC_CID + 1):
            cid = self._next_cid
            self._next_cid = cid + 1 if cid < c.LAST_DYNAMIC_CID else c.FIRST_DYNAMIC_CID
            existing = self._channels.get(cid)
            if existing is None or existing.state == "closed":
                self._channels.pop(cid, None)
                return cid
        raise L2capError(c.KErrInUse, f"{self.addr}: no free channel id")

    def _page_attempt(self, acl: _AclLink) -> None:
        if self._acl.get(acl.peer) is not acl or self.closed:
            return
        now = self.now_us()
        if acl.peer in self._peers and self.model.in_range(self._distance(acl.peer)):
            self._link_up(acl)
            for ch in acl.waiting:
                if ch.state == "paging":
                    self._start_connection(ch)
            acl.waiting.clear()
        elif now < acl.started_us + self.model.page_timeout_us:
            retry = min(now + self.model.supervision_check_us, acl.started_us + self.model.page_timeout_us)
            acl.timer = self.timeline.call_at(retry, lambda: self._page_attempt(acl))
        else:
            del self._acl[acl.peer]
            for ch in acl.waiting:
                if ch.state == "paging":
                    self._fail(ch, c.KErrHCIPageTimeout)

    def _link_up(self, acl: _AclLink) -> None:
        acl.state = "up"
        acl.last_heard_us = self.now_us()
        acl.last_delivery_us = max(acl.last_delivery_us, self.now_us())
        self._schedule_supervision(acl)

    def _schedule_supervision(self, acl: _AclLink) -> None:
        acl.timer = self.timeline.call_at(self.now_us() + self.model.supervision_check_us,
                                          lambda: self._supervise(acl))

    def _supervise(self, acl: _AclLink) -> None:
        """The baseband keeps polling a link: in range it is heard (held frames go out); silent too long, it drops."""
        if self._acl.get(acl.peer) is not acl or self.closed:
            return
        now = self.now_us()
        if self.model.in_range(self._distance(acl.peer)):
            acl.last_heard_us = now
            held = list(acl.held)
            acl.held.clear()
            for frame in held:
                self._transmit(acl.peer, frame)
        elif now - acl.last_heard_us >= self.model.supervision_timeout_us:
            log.info("%s: link to %s lost after %d us of silence", self.addr, acl.peer, now - acl.last_heard_us)
            self._link_lost(acl.peer, c.KErrHCILinkDisconnection, notify=True)
            return
        self._schedule_supervision(acl)

    def _link_lost(self, peer: str, reason: int, notify: bool) -> None:
        acl = self._acl.pop(peer, None)
        if acl is None:
            return
        if acl.timer is not None:
            acl.timer.cancel()
        if notify and peer in self._peers:
            self._put(peer, f.KIND_DETACH, f.detach_body(reason), 0)  # emulator control plane, not the radio
        for ident, (ch, timer) in list(self._pending.items()):
            if ch.peer == peer:
                timer.cancel()
                del self._pending[ident]
        for ch in list(self._channels.values()):
            if ch.peer == peer and ch.state != "closed":
                self._fail(ch, reason)

    # --- receive path

    def feed(self, data: bytes) -> None:
        """Process one raw envelope now, as if it had just been released: for replay and fuzzing. Malformed
        input is counted in `counters` (or in `auth.counters`), never raised."""
        data = self._open(bytes(data))
        if data is None:
            return
        try:
            env = f.Envelope.decode(data)
        except f.FrameError as exc:
            self.counters.malformed_envelopes += 1
            log.warning("%s: dropped a malformed envelope: %s", self.addr, exc)
            return
        if env.dst != self.addr:
            self.counters.wrong_destination += 1
            return
        self._handle_envelope(env)

    def _handle_envelope(self, env: f.Envelope) -> None:
        if self.closed:
            return
        if env.src not in self._peers:
            self.counters.from_unknown_peer += 1
            return
        if env.kind == f.KIND_DETACH:
            try:
                reason = f.parse_detach(env.body)
            except f.FrameError:
                self.counters.malformed_frames += 1
                return
            self._link_lost(env.src, reason, notify=False)
            return
        try:
            cid, payload = f.parse_basic_frame(env.body)
        except f.FrameError as exc:
            self.counters.malformed_frames += 1
            log.warning("%s: bad frame from %s: %s", self.addr, env.src, exc)
            return
        acl = self._acl.get(env.src)
        if acl is None or acl.state != "up":
            # The peer paged us: the ACL link exists from its first frame on.
            waiting = acl.waiting if acl is not None else []
            if acl is not None and acl.timer is not None:
                acl.timer.cancel()
            acl = _AclLink(env.src, "up", started_us=self.now_us())
            self._acl[env.src] = acl
            self._link_up(acl)
            for ch in waiting:
                if ch.state == "paging":
                    self._start_connection(ch)
        acl.last_heard_us = self.now_us()
        if cid == c.SIGNALLING_CID:
            try:
                commands = f.decode_commands(payload)
            except f.FrameError as exc:
                self.counters.malformed_frames += 1
                log.warning("%s: bad signalling from %s: %s", self.addr, env.src, exc)
                return
            for cmd in commands:
                self._on_command(env.src, cmd)
            return
        ch = self._channels.get(cid)
        if ch is None or ch.peer != env.src or ch.state != "open":
            self.counters.unknown_cid += 1
            return
        if len(payload) > ch.incoming_mtu:
            self.counters.oversize_sdus_dropped += 1
            return
        self.counters.sdus_received += 1
        self._emit(SduReceived(self.now_us(), ch, payload))

