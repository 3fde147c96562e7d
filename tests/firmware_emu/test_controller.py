"""Controller: host mux, phonelink commands, playback as one SYNC WRITE per tick, load guard, flash deploy."""

from __future__ import annotations

import struct
import zlib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge import dynamixel as dx
from bridge import phonelink as pl
from bridge.phonelink import ErrorCode, MotionResult, MsgType
from bridge.stream import memory_pair
from firmware_emu import control_table as ct
from firmware_emu import flash as fl
from firmware_emu.bus import LocalBusPort, ServoBus
from firmware_emu.controller import Controller, HostMux
from firmware_emu.load_guard import LoadGuard
from firmware_emu.motion.model import MotionPage, MotionSet, MotionStep
from firmware_emu.motion.project_format import dumps_project
from helpers import REPO

TICK = 8000
JOINTS = list(range(1, 19))


def motion_set() -> MotionSet:
    def pose(v: int) -> dict[int, int]:
        return {j: v for j in JOINTS}

    pages = {
        1: MotionPage(1, [MotionStep(pose(540), 0, 10), MotionStep(pose(512), 5, 10)], name="wiggle"),
        # 2 -> 3 (loops on itself) -> exit 4
        2: MotionPage(2, [MotionStep(pose(520), 0, 5)], name="start", next=3),
        3: MotionPage(3, [MotionStep(pose(530), 0, 10), MotionStep(pose(510), 0, 10)], name="mid", next=3,
                      exit=4),
        4: MotionPage(4, [MotionStep(pose(512), 0, 5)], name="end"),
    }
    return MotionSet("test", JOINTS, pages, commands={"forward": 2})


class Rig:
    def __init__(self, state_dir: str | None = None, guard: LoadGuard | None = None) -> None:
        self.servos = ServoBus.humanoid()
        self.bus_log: list[bytes] = []
        self.bus = LocalBusPort(self.servos, tap=lambda d, b: self.bus_log.append(b) if d == "host->bus" else None)
        self.phone, host = memory_pair("phone", "controller")
        self.ctl = Controller(motion_set(), self.bus, host, state_dir=state_dir, guard=guard or LoadGuard())
        self.now = 0
        self.parser = pl.MessageParser()

    def ticks(self, n: int) -> list[pl.Message]:
        out = []
        for _ in range(n):
            self.now += TICK
            self.servos.advance(TICK)
            self.ctl.tick(self.now)
            out += self.parser.feed(self.phone.read())
        return out

    def ask(self, msg: pl.Message | bytes) -> list[pl.Message]:
        self.phone.write(msg if isinstance(msg, bytes) else msg.encode())
        return self.ticks(1)


def test_mux_splits_interleaved_protocols_and_skips_garbage() -> None:
    mux = HostMux()
    ping = dx.instruction(1, dx.PING)
    hello = pl.Message(MsgType.HELLO, 3).encode()
    stream = b"\x00\x13" + ping + hello + b"\x77\xff\x00" + ping
    items = []
    for i in range(0, len(stream), 5):
        items += mux.feed(stream[i : i + 5])
    assert [k for k, _ in items] == ["dxl", "msg", "dxl"]
    assert items[1][1].type == MsgType.HELLO and items[0][1] == ping and mux.garbage_bytes == 5
    # A broken phonelink header announces a long frame; the 100 ms gap rule gets the stream back.
    assert mux.feed(b"\xa5\x5a\x01\x77\xff\x01", now_us=0) == []
    assert mux.feed(ping, now_us=150_000) == [("dxl", ping)]
    bad = bytearray(hello)
    bad[-1] ^= 1
    assert mux.feed(bytes(bad)) == [] and mux.message_counters.crc_errors == 1
    assert mux.feed(ping[:3], now_us=190_000) == []
    assert mux.feed(ping[3:], now_us=400_000) == [] and mux.gap_drops == 2


def test_hello_identity_and_bad_requests_get_errors() -> None:
    rig = Rig()
    (ident,) = rig.ask(pl.Message(MsgType.HELLO, 9))
    assert ident.type == MsgType.IDENTITY and ident.seq == 9
    major, minor, page, slot, slots, servos = struct.unpack_from("<BBHIBB", ident.payload)
    assert (page, slot, slots, servos) == (fl.PAGE_SIZE, fl.SLOT_SIZE, 2, 18)
    assert ident.payload[10:] == b"maslam-cm5-emu"
    cases = [
        (pl.Message(0x42, 1), ErrorCode.UNKNOWN_TYPE),
        (pl.Message(MsgType.PLAY, 2, b"\x01"), ErrorCode.BAD_LENGTH),
        (pl.play(3, 99), ErrorCode.NO_SUCH_PAGE),
        (pl.Message(MsgType.HELLO, 4, version=2), ErrorCode.BAD_VERSION),
        (pl.Message(MsgType.DXL, 5, b"\xff\xff\x01"), ErrorCode.BAD_ARGUMENT),
        (pl.Message(MsgType.FLASH_READ, 6, b"\x00"), ErrorCode.BAD_LENGTH),
    ]
    for req, code in cases:
        (reply,) = rig.ask(req)
        assert reply.type == MsgType.ERROR and reply.seq == req.seq and reply.payload[1] == code, req
        assert reply.payload[0] == req.type & 0xFF and len(reply.payload) > 2  # says what went wrong


def test_play_sends_one_sync_write_per_tick_and_reports_done() -> None:
    rig = Rig(guard=LoadGuard(enabled=False))
    (ack,) = rig.ask(pl.play(7, 1))
    assert ack.type == MsgType.ACK and ack.payload == bytes((MsgType.PLAY,))
    assert rig.servos.servo(1).torque_enabled
    rig.bus_log.clear()
    events = rig.ticks(40)
    syncs = [b for b in rig.bus_log if b[2] == dx.BROADCAST_ID and b[4] == dx.SYNC_WRITE]
    # 10 + 10 move ticks + 5 pause ticks = 25, the first sent in the tick that served PLAY; nothing else
    assert len(syncs) == 24 and len(rig.bus_log) == 24
    (done,) = [e for e in events if e.type == MsgType.MOTION_DONE]
    page, result, steps = struct.unpack("<HBH", done.payload)
    assert (page, result) == (1, MotionResult.COMPLETED)
    assert abs(rig.servos.servo(5).present_position - 512) <= 2


def test_looping_play_count_stop_and_busy() -> None:
    rig = Rig(guard=LoadGuard(enabled=False))
    rig.ask(pl.play(1, 2, 2))
    (busy,) = rig.ask(pl.play(2, 1))
    assert busy.payload[1] == ErrorCode.BUSY
    events = rig.ticks(200)
    (done,) = [e for e in events if e.type == MsgType.MOTION_DONE]
    assert struct.unpack("<HBH", done.payload) == (2, MotionResult.COMPLETED, 2)
    rig.ask(pl.play(3, 2, 0))
    rig.ticks(50)
    (ack,) = rig.ask(pl.Message(MsgType.STOP, 4))
    assert ack.type == MsgType.ACK
    events = rig.ticks(60)
    (done,) = [e for e in events if e.type == MsgType.MOTION_DONE]
    assert struct.unpack("<HBH", done.payload)[1] == MotionResult.STOPPED


def test_dxl_pass_through_raw_and_in_messages() -> None:
    rig = Rig(guard=LoadGuard(enabled=False))
    rig.phone.write(dx.read(3, ct.MODEL, 2))
    rig.ticks(1)
    # raw replies come back raw (the phonelink parser sees them as garbage)
    rig.phone.write(dx.instruction(4, dx.PING))
    rig.ctl.poll_host(rig.now)
    assert rig.phone.read() == dx.status(4, 0)
    (reply,) = rig.ask(pl.Message(MsgType.DXL, 8, dx.read(2, ct.PRESENT_TEMPERATURE, 1)))
    assert reply.type == MsgType.DXL_REPLY and reply.payload == dx.status(2, 0, b"\x20")
    (silent,) = rig.ask(pl.Message(MsgType.DXL, 9, dx.write(dx.BROADCAST_ID, ct.LED, b"\x01")))
    assert silent.type == MsgType.DXL_REPLY and silent.payload == b""


def test_wall_push_raises_alarm_halts_and_recover_restores() -> None:
    rig = Rig()
    rig.ask(pl.play(1, 3, 0))
    rig.ticks(20)
    rig.servos.servo(13).external_torque_nm = -1.3  # knee against a wall
    events = rig.ticks(19 * 4)
    kinds = [e.type for e in events]
    assert MsgType.ALARM in kinds
    alarm = next(e for e in events if e.type == MsgType.ALARM)
    servo_id, bits, load = struct.unpack("<BBH", alarm.payload)
    assert servo_id == 13 and (load & 0x3FF) >= 700
    done = next(e for e in events if e.type == MsgType.MOTION_DONE)
    assert struct.unpack("<HBH", done.payload)[1] == MotionResult.HALTED
    assert not any(rig.servos.servo(i).torque_enabled for i in JOINTS)  # torque_off policy
    (refused,) = rig.ask(pl.play(5, 2))
    assert refused.payload[1] == ErrorCode.ALARM_ACTIVE
    (status,) = rig.ask(pl.Message(MsgType.STATUS, 6))
    flags, page, a_id, a_bits, a_load, volts, temp = struct.unpack("<BHBBHBB", status.payload)
    assert flags & 2 and a_id == 13 and 100 <= volts <= 125 and temp >= 30
    rig.servos.servo(13).external_torque_nm = 0.0
    (ack,) = rig.ask(pl.Message(MsgType.RECOVER, 7))
    assert ack.type == MsgType.ACK
    assert all(rig.servos.servo(i).torque_enabled and rig.servos.servo(i).torque_limit == 1023 for i in JOINTS)
    (ok,) = rig.ask(pl.play(8, 1))
    assert ok.type == MsgType.ACK


def test_reduced_policy_lowers_torque_limit_instead() -> None:
    rig = Rig(guard=LoadGuard(policy="reduced", servo_ids=(13,)))
    rig.ask(pl.play(1, 2, 0))
    rig.servos.servo(13).external_torque_nm = -1.2
    events = rig.ticks(10)
    assert any(e.type == MsgType.ALARM for e in events)
    assert rig.servos.servo(1).torque_enabled and rig.servos.servo(1).torque_limit == 256


def deploy(rig: Rig, image: bytes, crc: int | None = None) -> pl.Message:
    assert rig.ask(pl.Message(MsgType.FLASH_ERASE, 1))[0].type == MsgType.ACK
    for off in range(0, len(image), 200):
        (ack,) = rig.ask(pl.Message(MsgType.FLASH_WRITE, 2, struct.pack("<I", off) + image[off : off + 200]))
        assert ack.type == MsgType.ACK
    (verify,) = rig.ask(pl.Message(MsgType.FLASH_VERIFY, 3))
    assert struct.unpack("<II", verify.payload) == (len(image), zlib.crc32(image))
    (commit,) = rig.ask(pl.Message(MsgType.FLASH_COMMIT, 4, struct.pack("<I", zlib.crc32(image) if crc is None
                                                                          else crc)))
    return commit


def test_flash_deploy_commit_reboot_and_read_back(tmp_path) -> None:
    rig = Rig(state_dir=str(tmp_path), guard=LoadGuard(enabled=False))
    ms = motion_set()
    ms.pages[9] = MotionPage(9, [MotionStep({j: 600 for j in JOINTS}, 0, 3)], name="new")
    image = fl.encode_image({fl.SECTION_MOTION: dumps_project(ms).encode()}, 1)
    assert deploy(rig, image, crc=123).payload[1] == ErrorCode.FLASH
    assert deploy(rig, fl.encode_image({fl.SECTION_MOTION: b"{not json"}, 1)).payload[1] == ErrorCode.FLASH
    assert deploy(rig, image).type == MsgType.ACK
    assert rig.ask(pl.play(5, 9))[0].payload[1] == ErrorCode.NO_SUCH_PAGE  # not before a reboot
    assert rig.ask(pl.Message(MsgType.REBOOT, 6))[0].type == MsgType.ACK
    assert rig.ask(pl.play(7, 9))[0].type == MsgType.ACK
    (data,) = rig.ask(pl.Message(MsgType.FLASH_READ, 8, struct.pack("<IH", 0, 4)))
    assert data.type == MsgType.FLASH_DATA and data.payload == struct.pack("<I", 0) + fl.MAGIC
    # a fresh controller on the same state boots the deployed set
    again = Rig(state_dir=str(tmp_path), guard=LoadGuard(enabled=False))
    assert 9 in again.ctl.motion_set.pages


def test_controller_rejects_bad_construction() -> None:
    a, b = memory_pair()
    with pytest.raises(ValueError, match="tick_us"):
        Controller(None, a, b, tick_us=0)
    with pytest.raises(ValueError, match="alarm policy"):
        LoadGuard(policy="explode")


def humanoid_rig(guard: LoadGuard | None = None) -> Rig:
    from firmware_emu.motion.loader import load_motion_file
    from motions import default_motion_path

    ms, _ = load_motion_file(default_motion_path())
    rig = Rig(guard=guard or LoadGuard())
    rig.ctl = Controller(ms, rig.bus, rig.ctl.host)
    return rig


def test_project_walk_forward_three_steps_then_done() -> None:
    rig = humanoid_rig()
    page = rig.ctl.motion_set.commands["forward"]
    assert rig.ask(pl.play(1, page, 3))[0].type == MsgType.ACK
    events = []
    for _ in range(40):
        events += rig.ticks(50)
        if any(e.type == MsgType.MOTION_DONE for e in events):
            break
    (done,) = [e for e in events if e.type == MsgType.MOTION_DONE]
    assert struct.unpack("<HBH", done.payload) == (page, MotionResult.COMPLETED, 3)
    assert not any(e.type == MsgType.ALARM for e in events)  # walking in free space never trips the guard
    assert rig.servos.positions() != [0] + [512] * 18  # the legs moved


def test_leg_against_a_wall_during_a_walk_alarms_the_phone() -> None:
    rig = humanoid_rig()
    rig.ask(pl.play(1, rig.ctl.motion_set.commands["forward"], 0))
    rig.ticks(30)
    for leg in (11, 13, 15):
        rig.servos.servo(leg).external_torque_nm = 1.4  # the wall pushes the swing leg back
    events = rig.ticks(18 * 5)
    alarm = next(e for e in events if e.type == MsgType.ALARM)
    assert struct.unpack("<BBH", alarm.payload)[0] in (11, 13, 15)
    done = next(e for e in events if e.type == MsgType.MOTION_DONE)
    assert struct.unpack("<HBH", done.payload)[1] == MotionResult.HALTED


REQUESTS = [int(t) for t in MsgType if t < 0x7F]


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(REQUESTS + [0x00, 0x42, 0x80, 0xA0]), st.integers(0, 255),
                          st.binary(max_size=12)), min_size=1, max_size=6))
def test_random_requests_get_exactly_one_reply_each_and_never_raise(reqs) -> None:
    rig = Rig(guard=LoadGuard(enabled=False))
    for mtype, seq, payload in reqs:
        replies = [m for m in rig.ask(pl.Message(mtype, seq, payload)) if m.type < MsgType.MOTION_DONE]
        assert len(replies) == 1 and replies[0].seq == seq, (mtype, payload)
        if mtype not in REQUESTS:
            assert replies[0].type == MsgType.ERROR and replies[0].payload[1] == ErrorCode.UNKNOWN_TYPE


def test_state_dir_that_is_a_file_is_a_usage_error(tmp_path) -> None:
    import subprocess
    import sys

    bad = tmp_path / "file"
    bad.write_text("x")
    proc = subprocess.run([sys.executable, "-m", "tools.cli", "controller", "--state", str(bad)],
                          cwd=REPO, capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and "--state" in proc.stderr and "Traceback" not in proc.stderr
