"""`python -m benchmarks.fuzz`: every parser and engine fed random and mutated valid inputs; crashes and hangs counted.

Why: issue 18 found a traceback in 14 of 121 bad files by hand; a parser is only trusted once nothing it is fed can
make it do anything but return a result or raise its own error (a `MaslamError`: the kind the command line turns
into one line). For each target this feeds `--count` inputs, each a seeded mutation of a valid input (bit flips,
byte inserts and deletions, truncation, duplicated or spliced chunks, boundary bytes) or, one in eight, random
bytes; a *crash* is any other exception, a *hang* an input that takes more than `--hang-s` of CPU time (wall time
on a shared machine measures the neighbours: at load 20 a 10 ms input can wait a second). It prints one row per
target: inputs, inputs/s (per core), crashes, hangs, and the first crashing input (hex) to reproduce it. Seeded: the
same `--seed` and `--count` feed the same inputs. No coverage-guided fuzzer is used (none installs cleanly here); the
mutations start from real messages and files, which is what reaches deep into these small parsers.

    python -m benchmarks.fuzz --count 100000          # every target
    python -m benchmarks.fuzz --count 1000000 --only team,world_link
"""

from __future__ import annotations

import argparse
import json
import random
import struct
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from bridge.errors import MaslamError

Target = Callable[[bytes], object]


@dataclass
class Row:
    name: str
    inputs: int = 0
    seconds: float = 0.0
    crashes: int = 0
    hangs: int = 0
    slowest_s: float = 0.0
    first_crash: str = ""
    slowest_input: str = ""  # chunk and hex (first 64 bytes) of the slowest input, to time it alone
    kinds: dict[str, int] = field(default_factory=dict)


def _mutate(rng: random.Random, seeds: list[bytes]) -> bytes:
    """One mutated input. Python's own generator: each input takes a dozen scalar draws, where numpy's per-call
    overhead cost more than most targets' parsing."""
    randrange = rng.randrange
    if rng.random() < 0.125:
        return rng.randbytes(randrange(300))
    data = bytearray(seeds[randrange(len(seeds))])
    for _ in range(randrange(1, 5)):
        op = randrange(7)
        n = len(data)
        if op == 0 and n:  # flip bits
            for _ in range(randrange(1, 4)):
                pos = randrange(n * 8)
                data[pos >> 3] ^= 1 << (pos & 7)
        elif op == 1 and n:  # a boundary byte
            data[randrange(n)] = _BOUNDARY[randrange(len(_BOUNDARY))]
        elif op == 2:  # insert bytes
            pos = randrange(n + 1)
            data[pos:pos] = rng.randbytes(randrange(1, 9))
        elif op == 3 and n:  # delete bytes
            pos = randrange(n)
            del data[pos:pos + randrange(1, 9)]
        elif op == 4 and n:  # truncate
            del data[randrange(n):]
        elif op == 5 and n:  # duplicate a chunk
            a = randrange(n)
            b = min(n, a + randrange(1, 33))
            data[a:a] = data[a:b]
        elif op == 6:  # splice with another seed
            other = seeds[randrange(len(seeds))]
            cut = randrange(len(data) + 1)
            data = data[:cut] + other[randrange(len(other) + 1):]
    return bytes(data)


_BOUNDARY = (0x00, 0x01, 0x7F, 0x80, 0xFE, 0xFF)


# -- targets: (valid inputs to mutate, the function under test) ------------------------------------------------


def _team() -> tuple[list[bytes], Target]:
    from bridge import crc
    from phone_app import team

    msgs = [team.TeamMessage(1, 7, 16, 16, (1000, 2000, 300)),
            team.TeamMessage(2, 65535, 16, 16, (-5, 3000, 65535), (10, 10, 0), (team.Ack(1, 5, 0xFF),),
                             tuple(range(0, 256, 3)), tuple(range(1, 87)), True, (True,) * 86),
            team.TeamMessage(0, 1, 16, 16, (0, 0, 0), cells=(5, 6, 7, 200), values=(255, 0, 9, 1), seen_first_row=2,
                             seen_rows=(True, False) * 16)]
    seeds = [team.encode(m) for m in msgs]

    def target(d: bytes) -> object:
        # Half the inputs get their CRC made right again, so the mutations reach the fields behind it.
        if len(d) > 2 and d[-1] & 1:
            d = d[:-2] + struct.pack("<H", crc.x25(d[:-2]))
        return team.decode(d, rows=16, cols=16, bounds_mm=(-1000, -1000, 5000, 5000))
    return seeds, target


def _world_link() -> tuple[list[bytes], Target]:
    from bridge import world_link as wl

    msgs = [wl.Hello("Rogue"), wl.Welcome(0, 3, 16, 16, 250, (100, 200, 300), 2, 235000, 100), wl.Refused("full"),
            wl.Deployed(5), wl.Joints(8000, (512,) * 18, (1, 2, 3), (4, 5, 6)), wl.Torques(1, (0.5,) * 18),
            wl.Accel(3, (1, -2, 64)), wl.FrameRequest(9), wl.Neighbours({"00:02:EE:00:00:02": 1.5}),
            wl.Report(1, False, np.zeros((4, 4), np.uint8), (1, 2, 3), {"frames": 5}, {"vision": 9}), wl.End(9),
            wl.Bye(), wl.Frame(1, 2, wl.FrameEncoding.RAW, bytes(wl.FRAME_W * wl.FRAME_H * 3))]
    return [wl.encode(m, i) for i, m in enumerate(msgs)], wl.decode


def _auth() -> tuple[list[bytes], Target]:
    from bridge.auth import Authenticator, MissionKey

    auth = Authenticator(MissionKey(bytes(range(32))))
    seeds = [auth.seal(b"x" * n, b"ctx") for n in (0, 5, 64, 600)]

    def target(d: bytes) -> object:
        return auth.open(d, "peer", b"ctx")  # never raises: None when dropped
    return seeds, target


def _l2cap() -> tuple[list[bytes], Target]:
    from bridge.l2cap import frames as f

    env = f.Envelope(f.KIND_RADIO, "00:02:EE:00:00:01", "00:02:EE:00:00:02", 5, 100, f.basic_frame(0x40, b"hi" * 9))
    sig = f.basic_frame(1, bytes([0x02, 1, 4, 0, 0x01, 0x10, 0x40, 0x00]))
    seeds = [env.encode(), f.Envelope(f.KIND_DETACH, env.src, env.dst, 1, 0, f.detach_body(19)).encode(),
             f.Envelope(f.KIND_RADIO, env.src, env.dst, 2, 0, sig).encode()]

    def target(d: bytes) -> object:
        e = f.Envelope.decode(d)
        if e.kind == f.KIND_DETACH:
            return f.parse_detach(e.body)
        cid, payload = f.parse_basic_frame(e.body)
        return f.decode_commands(payload) if cid == 1 else payload
    return seeds, target


def _phonelink() -> tuple[list[bytes], Target]:
    from bridge import phonelink as pl

    seeds = [pl.play(1, 3, 1).encode() + pl.hello(2).encode(), pl.flash_write(3, 64, b"\x55" * 40).encode(),
             pl.motion_done(4, 2, pl.MotionResult(0), 7).encode(), pl.dxl(5, b"\xff\xff\x01\x02\x01\xfb").encode()]
    parser = pl.MessageParser()
    return seeds, parser.feed


def _dynamixel() -> tuple[list[bytes], Target]:
    from bridge import dynamixel as dx

    seeds = [dx.instruction(1, dx.PING), dx.read(3, 36, 2), dx.write(4, 30, b"\x00\x02"),
             dx.sync_write(30, 2, {i: b"\x00\x02" for i in range(1, 19)}), dx.status(1, 0, b"\x10")]
    parser = dx.PacketParser()
    return seeds, parser.feed


def _bus() -> tuple[list[bytes], Target]:
    from bridge import dynamixel as dx
    from firmware_emu.bus import ServoBus

    bus = ServoBus.humanoid(18)
    seeds = [dx.instruction(1, dx.PING), dx.read(3, 36, 2), dx.write(4, 30, b"\x00\x02"),
             dx.sync_write(30, 2, {i: b"\x00\x02" for i in range(1, 19)})]
    return seeds, bus.feed


def _sir() -> tuple[list[bytes], Target]:
    from bridge.irda import sir

    rx = sir.SirReceiver(max_frame=2100)
    return [sir.wrap(b"\x03\x93" + bytes(range(40)), 2), sir.wrap(b"\xc0\x7d\xc1" * 5)], rx.feed


def _flash() -> tuple[list[bytes], Target]:
    from firmware_emu import flash as fl

    seeds = [fl.encode_image({fl.SECTION_MOTION: b"m" * 300, fl.SECTION_SERVOS: b"s" * 50}, 3)]
    return seeds, lambda d: fl.decode_image(d, "fuzz")


def _arena_text() -> tuple[list[bytes], Target]:
    from importlib import resources

    from world.arena import parse_arena_text

    seeds = [resources.files("world").joinpath(f"arenas/{n}.txt").read_bytes() for n in ("arena1", "arena2")]
    return seeds, lambda d: parse_arena_text(d.decode("utf-8", errors="replace"), "fuzz.txt")


def _arena_png() -> tuple[list[bytes], Target]:
    import os
    import tempfile

    import cv2

    from world.arena import load_arena

    folder = tempfile.mkdtemp(prefix="maslam-fuzz-")
    path = os.path.join(folder, "fuzz.png")
    rgb = np.full((8, 8, 3), 255, np.uint8)
    rgb[0] = 0
    rgb[4, 4] = (0, 255, 0)
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    assert ok

    def target(d: bytes) -> object:
        with open(path, "wb") as fh:
            fh.write(d)
        return load_arena(path)
    return [buf.tobytes()], target


def _mtn() -> tuple[list[bytes], Target]:
    from firmware_emu.motion.mtn import parse_mtn

    lines = ["type=motion", "version=1.00", "enable=0" + " 1" * 18 + " 0" * 7]
    for n in range(1, 256):
        lines += ["page_begin", f"name={'Bow' if n == 1 else ''}", "compliance=" + " ".join(["5"] * 26),
                  "play_param=0 0 1 1.0 32"]
        if n == 1:
            lines.append("step=" + " ".join(["512"] * 26) + " 0.000 0.296")
        lines.append("page_end")
    return [("\n".join(lines) + "\n").encode()], lambda d: parse_mtn(d, "fuzz.mtn")


def _motion512() -> tuple[list[bytes], Target]:
    from firmware_emu.motion import motion512 as m5

    def fixed(data: bytes) -> bytes:
        out = bytearray(data)
        for n in range(m5.PAGE_COUNT):
            page = out[n * m5.PAGE_SIZE:(n + 1) * m5.PAGE_SIZE]
            out[n * m5.PAGE_SIZE + 31] = m5.checksum_byte(bytes(page))
        return bytes(out)

    seeds = [fixed(bytes(m5.FILE_SIZE))]
    page = bytearray(m5.PAGE_SIZE)  # page 1: one step of servos 1..18 at 512, speed 32, repeat 1
    page[:4] = b"Bow\0"
    page[15], page[20], page[22] = 1, 1, 32
    page[32:63] = b"\x55" * 31  # compliance slopes 5/5
    page[64:64 + 62] = b"".join((512).to_bytes(2, "little") if 1 <= i <= 18 else (0x4000).to_bytes(2, "little")
                                for i in range(31))
    one = bytearray(seeds[0])
    one[m5.PAGE_SIZE:2 * m5.PAGE_SIZE] = page
    seeds.append(fixed(bytes(one)))

    def target(d: bytes) -> object:
        if len(d) == m5.FILE_SIZE and d[7] & 1:  # half: checksums made right, so the page fields are reached
            d = fixed(d)
        return m5.parse_motion512(d, "fuzz.bin")
    return seeds, target


def _project() -> tuple[list[bytes], Target]:
    from firmware_emu.motion.model import MotionPage, MotionSet, MotionStep
    from firmware_emu.motion.project_format import dumps_project, parse_project

    ms = MotionSet("fuzz", [1, 2, 3], {1: MotionPage(1, [MotionStep({1: 512, 2: 500, 3: 10}, 0, 10)], name="a"),
                                       2: MotionPage(2, [MotionStep({1: 1, 2: 2, 3: 3}, 4, 5)], next=1)},
                   commands={"stand": 1})
    return [dumps_project(ms).encode()], lambda d: parse_project(d.decode("utf-8", errors="replace"), "fuzz.json")


def _servo_config() -> tuple[list[bytes], Target]:
    from bridge.limits import loads_json
    from host.deploy import parse_servo_config

    doc = {"format": "maslam-servo-config", "version": 1, "defaults": {"return_delay": 0},
           "servos": [{"id": 1, "cw_limit": 0, "ccw_limit": 1023}, {"id": 2, "new_id": 7}]}
    return [json.dumps(doc).encode()], lambda d: parse_servo_config(loads_json(d, "fuzz.json"), "fuzz.json")


def _team_node() -> tuple[list[bytes], Target]:
    """The team engine behind the codec: acks, teammates, landmark merges into a real map."""
    from bridge import crc
    from phone_app import team

    seeds, _ = _team()
    node = team.TeamNode(0, 16, 16)
    grid = np.zeros((16, 16), np.int16)
    kind = np.zeros((16, 16), np.uint8)
    seen = np.zeros((16, 16), bool)
    clock = [0]

    def target(d: bytes) -> object:
        if len(d) > 2 and d[-1] & 1:
            d = d[:-2] + struct.pack("<H", crc.x25(d[:-2]))
        clock[0] += 40_000
        return node.receive(d, clock[0], grid=grid, kind=kind, seen=seen)
    return seeds, target


def _irlap() -> tuple[list[bytes], Target]:
    """Both IrLAP stations fed frames: the seeds are every frame of a real discovery, connection, data exchange and
    disconnection between a Primary and a Secondary, so mutations land in every state's handlers."""
    from bridge.irda import irlap

    def pair() -> tuple[irlap.Primary, irlap.Secondary]:
        return (irlap.Primary(0x1234ABCD, "phone", irlap.Qos.station()),
                irlap.Secondary(0x0BADF00D, "chip", irlap.Qos.station(data_size=64)))

    pri, sec = pair()
    seeds: list[bytes] = []
    to_sec: list[bytes] = []
    to_pri: list[bytes] = []
    for step in range(400):
        now = step * 5_000
        if step == 60:
            pri.send(b"play motion 3" * 8)
            sec.send(b"motion done" * 6)
        if step == 300:
            pri.disconnect()
        out_pri = [f for raw in to_pri for f in pri.feed(raw, now)] + pri.tick(now)
        out_sec = [f for raw in to_sec for f in sec.feed(raw, now)] + sec.tick(now)
        seeds += out_pri + out_sec
        to_sec, to_pri = out_pri, out_sec
    if len(seeds) < 10:
        raise RuntimeError(f"irlap: the stations exchanged only {len(seeds)} frames; no seeds to mutate")
    stations = list(pair())
    clock = [0]

    def target(d: bytes) -> object:
        clock[0] += 3_000
        station = stations[clock[0] // 3_000 % 2]
        station.feed(d, clock[0])
        station.recv()
        return station.pop_events()
    return seeds, target


def _host_mux() -> tuple[list[bytes], Target]:
    from bridge import dynamixel as dx
    from bridge import phonelink as pl
    from firmware_emu.controller import HostMux

    seeds = [dx.read(3, 36, 2) + pl.play(1, 3, 1).encode(), pl.hello(2).encode() + dx.instruction(1, dx.PING),
             dx.sync_write(30, 2, {i: b"\x00\x02" for i in range(1, 19)}),
             pl.flash_write(3, 64, b"\x55" * 40).encode()]
    mux = HostMux()
    clock = [0]

    def target(d: bytes) -> object:
        clock[0] += 1_000
        return mux.feed(d, clock[0])
    return seeds, target


TARGETS: dict[str, Callable[[], tuple[list[bytes], Target]]] = {
    "team": _team, "world_link": _world_link, "auth": _auth, "l2cap": _l2cap, "phonelink": _phonelink,
    "dynamixel": _dynamixel, "bus": _bus, "sir": _sir, "flash": _flash, "arena_text": _arena_text,
    "arena_png": _arena_png, "mtn": _mtn, "motion512": _motion512, "project": _project, "servo_config": _servo_config,
    "team_node": _team_node, "irlap": _irlap, "host_mux": _host_mux,
}


CHUNK = 50_000  # inputs per job: a target's inputs are the same whatever --jobs is


def fuzz_chunk(name: str, chunk: int, count: int, seed: int = 0, hang_s: float = 1.0) -> Row:
    """Feed `count` inputs, chunk `chunk` of one target's campaign, to a fresh target."""
    seeds, target = TARGETS[name]()
    accepted = 0
    for s in seeds:  # valid inputs must go through: otherwise the mutations test nothing
        try:
            target(s)
            accepted += 1
        except MaslamError:
            pass
    if not accepted:
        raise RuntimeError(f"{name}: no seed input is accepted; the fuzzer would test only the first check")
    rng = random.Random(f"{seed}/{name}/{chunk}")
    row = Row(name)
    started = time.process_time()
    for _ in range(count):
        data = _mutate(rng, seeds)
        t0 = time.process_time()
        try:
            target(data)
            kind = "ok"
        except MaslamError:
            kind = "refused"
        except Exception as exc:  # noqa: BLE001 - what a fuzzer is for
            kind = f"crash {type(exc).__name__}"
            row.crashes += 1
            if not row.first_crash:
                row.first_crash = f"{type(exc).__name__}: {exc} <- chunk {chunk}: {data[:64].hex()}"
        took = time.process_time() - t0
        if took > row.slowest_s:
            row.slowest_s = took
            row.slowest_input = f"chunk {chunk}: {data[:64].hex()}"
        row.hangs += took > hang_s
        row.kinds[kind] = row.kinds.get(kind, 0) + 1
        row.inputs += 1
    row.seconds = time.process_time() - started  # CPU seconds: inputs/s is per core
    return row


def _chunks(count: int) -> list[tuple[int, int]]:
    return [(i, min(CHUNK, count - i * CHUNK)) for i in range((count + CHUNK - 1) // CHUNK)]


def merge(rows: list[Row]) -> Row:
    """One target's chunks as one row (inputs/s is then per core: the chunks' own seconds summed)."""
    out = Row(rows[0].name)
    for r in rows:
        out.inputs += r.inputs
        out.seconds += r.seconds
        out.crashes += r.crashes
        out.hangs += r.hangs
        if r.slowest_s >= out.slowest_s:
            out.slowest_s, out.slowest_input = r.slowest_s, r.slowest_input
        out.first_crash = out.first_crash or r.first_crash
        for k, v in r.kinds.items():
            out.kinds[k] = out.kinds.get(k, 0) + v
    return out


def fuzz(name: str, count: int, seed: int = 0, hang_s: float = 1.0) -> Row:
    """Feed `count` inputs to one target; a non-MaslamError exception is a crash, a slow input a hang."""
    return merge([fuzz_chunk(name, chunk, n, seed, hang_s) for chunk, n in _chunks(count)])


def _quiet() -> None:
    """The engines log what they refuse (a warning each); a million refusals would bury the table."""
    import logging

    logging.disable(logging.WARNING)


def main(argv: list[str] | None = None) -> int:
    from concurrent.futures import ProcessPoolExecutor

    from tqdm import tqdm

    parser = argparse.ArgumentParser(prog="python -m benchmarks.fuzz", description=__doc__.split("\n")[0])
    parser.add_argument("--count", type=int, default=10_000, help="inputs per target (default 10000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--only", default="", help="comma-separated targets (default all): " + ", ".join(TARGETS))
    parser.add_argument("--hang-s", type=float, default=1.0,
                        help="an input taking more CPU seconds than this is a hang (default 1)")
    parser.add_argument("--jobs", type=int, default=1, help=f"processes; each runs chunks of {CHUNK:,} inputs "
                        "(the same inputs whatever the number)")
    parser.add_argument("--json", default=None, help="also write the rows to this file")
    args = parser.parse_args(argv)
    names = [n.strip() for n in args.only.split(",") if n.strip()] or list(TARGETS)
    unknown = [n for n in names if n not in TARGETS]
    if unknown:
        parser.error(f"unknown target(s) {unknown}; choose from {', '.join(TARGETS)}")
    if args.count < 1 or args.jobs < 1:
        parser.error("--count and --jobs must be at least 1")
    jobs = [(name, chunk, n) for name in names for chunk, n in _chunks(args.count)]
    done: dict[str, list[Row]] = {name: [] for name in names}
    with ProcessPoolExecutor(args.jobs, initializer=_quiet) as pool, \
            tqdm(total=len(names) * args.count, unit="input", unit_scale=True, file=sys.stderr, leave=False) as bar:
        futures = [pool.submit(fuzz_chunk, name, chunk, n, args.seed, args.hang_s) for name, chunk, n in jobs]
        for (name, _, n), future in zip(jobs, futures, strict=True):
            done[name].append(future.result())
            bar.update(n)
    print(f"{'target':<13} {'inputs':>10} {'inputs/s':>10} {'refused %':>9} {'crashes':>7} {'hangs':>5} "
          f"{'slowest ms':>10}")
    rows = [merge(done[name]) for name in names]
    for row in rows:
        refused = 100 * row.kinds.get("refused", 0) / max(row.inputs, 1)
        print(f"{row.name:<13} {row.inputs:>10,} {row.inputs / max(row.seconds, 1e-9):>10,.0f} {refused:>9.1f} "
              f"{row.crashes:>7} {row.hangs:>5} {row.slowest_s * 1000:>10.1f}", flush=True)
        if row.first_crash:
            print(f"  first crash: {row.first_crash}", flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump([vars(r) for r in rows], fh, indent=1)
    return 1 if any(r.crashes or r.hangs for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
