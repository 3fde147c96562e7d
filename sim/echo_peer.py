"""A stand-alone emulated phone radio that echoes every SDU back: the far end for multi-process tests and demos.

    python -m sim.echo_peer --connect tcp/127.0.0.1:7447 --addr 00:00:00:00:00:02 --psm 0x1001

Runs in wall time (its own process, its own clock) until killed, SIGTERM/SIGINT, or stdin closing; with
`--virtual`, on a VirtualClock that this loop advances to follow wall time (like a process stepped by a world).
Prints one line `READY <addr>` on stdout once its presence is declared, then one `EVENT ...` line per event.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

from bridge.l2cap.channel import Connected, Disconnected, L2capError, PeerFound, PeerLost, SduReceived
from bridge.l2cap.constants import DEFAULT_MTU
from bridge.l2cap.device import BluetoothDevice
from bridge.zenoh_conf import EndpointError, check_endpoint, loopback_config, open_session
from world.clock import VirtualClock


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim.echo_peer", description=__doc__.split("\n")[0])
    parser.add_argument("--connect", action="append", default=[], help="Zenoh endpoint to connect to (repeatable)")
    parser.add_argument("--name", default="echo")
    parser.add_argument("--addr", default="00:00:00:00:EC:01")
    parser.add_argument("--psm", type=lambda s: int(s, 0), default=0x1001)
    parser.add_argument("--mtu", type=int, default=DEFAULT_MTU)
    parser.add_argument("--realm", default="default")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--virtual", action="store_true", help="use a VirtualClock advanced along wall time")
    parser.add_argument("--lease-ms", type=int, default=None, help="Zenoh lease: how soon a frozen peer is noticed")
    args = parser.parse_args(argv)
    try:
        for endpoint in args.connect:
            check_endpoint(endpoint)
    except EndpointError as exc:
        parser.error(str(exc))
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
    try:
        loopback_config(listen=[], connect=args.connect, lease_ms=args.lease_ms)
    except EndpointError as exc:
        parser.error(str(exc))
    with open_session(listen=[], connect=args.connect, lease_ms=args.lease_ms) as session:
        try:
            clock = VirtualClock() if args.virtual else None
            device = BluetoothDevice(args.name, args.addr, session, clock=clock, seed=args.seed, realm=args.realm)
            device.listen(args.psm, mtu=args.mtu)
        except L2capError as exc:
            print(f"ERROR {exc}", flush=True)
            return 2
        print(f"READY {device.addr}", flush=True)
        started = time.monotonic_ns()
        try:
            while not stop.is_set():
                if clock is not None:
                    clock.run_until((time.monotonic_ns() - started) // 1000)
                for event in device.poll():
                    if isinstance(event, SduReceived):
                        try:
                            event.channel.send(event.data)
                        except L2capError as exc:
                            print(f"EVENT send-failed {exc.code}", flush=True)
                    elif isinstance(event, Connected):
                        print(f"EVENT connected {event.channel.peer} out_mtu={event.channel.outgoing_mtu}", flush=True)
                    elif isinstance(event, Disconnected):
                        print(f"EVENT disconnected {event.channel.peer} {event.reason}", flush=True)
                    elif isinstance(event, PeerFound | PeerLost):
                        print(f"EVENT {type(event).__name__} {event.addr}", flush=True)
                time.sleep(0.0005)
        finally:
            device.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
