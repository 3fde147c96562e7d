"""Flash deploy engine against a real Controller (in-process wire), and the `maslam deploy` CLI's error paths."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import pytest

from bridge import phonelink as pl
from bridge.controller_client import PhonelinkClient
from bridge.phonelink import MsgType
from bridge.ports import pty_pair
from bridge.stream import memory_pair
from firmware_emu import flash as fl
from firmware_emu.bus import LocalBusPort, ServoBus
from firmware_emu.controller import Controller
from firmware_emu.load_guard import LoadGuard
from firmware_emu.motion.model import MotionPage, MotionSet, MotionStep
from firmware_emu.motion.project_format import to_document
from helpers import MTN
from host import deploy as dp
from host.devices import DeviceLost
from tools.cli import main

JOINTS = list(range(1, 19))
BLOCK = 64


def motion_set(name: str, value: int, pages: int = 6) -> MotionSet:
    out = {n: MotionPage(n, [MotionStep({j: value + n for j in JOINTS}, 0, 10)], name=f"p{n}")
           for n in range(1, pages + 1)}
    return MotionSet(name, JOINTS, out, commands={"stand": 1})


class Wire:
    """The deploy tool's port, wired straight into a Controller: every write is served at once (no clock).

    `mangle(frame) -> frame` may rewrite what the controller receives; `cut_after_writes` raises OSError (a
    pulled cable / killed tool) after that many FLASH_WRITE frames.
    """

    def __init__(self, ctl: Controller, phone: object, mangle=None, cut_after_writes: int | None = None) -> None:
        self.ctl, self.phone, self.mangle = ctl, phone, mangle
        self.cut_after_writes = cut_after_writes
        self.flash_writes = 0

    def write(self, data: bytes) -> int:
        if data[3:4] == bytes((MsgType.FLASH_WRITE,)):
            if self.cut_after_writes is not None and self.flash_writes >= self.cut_after_writes:
                raise OSError("cable pulled")
            self.flash_writes += 1
        self.phone.write(self.mangle(data) if self.mangle else data)
        self.ctl.poll_host()
        return len(data)

    def read(self, size: int = -1) -> bytes:
        return self.phone.read(size)

    @property
    def in_waiting(self) -> int:
        return self.phone.in_waiting

    def close(self) -> None:
        pass


def controller(state_dir: str | None = None, name: str = "maslam-cm5-emu") -> tuple[Controller, object]:
    phone, host = memory_pair("tool", "controller")
    ctl = Controller(motion_set("factory", 400), LocalBusPort(ServoBus.humanoid()), host, state_dir=state_dir,
                     name=name, guard=LoadGuard(enabled=False))
    return ctl, phone


def deployer(wire: Wire, ms: MotionSet, config: dict | None = None, **kw) -> dp.FlashDeployer:
    sections = dp.image_sections(ms, config)
    client = PhonelinkClient(wire, timeout_s=0.05, retries=1)
    return dp.FlashDeployer(client, dp.build_image(sections), sections, block_size=BLOCK, **kw)


def test_staging_survives_a_restart_and_pads_with_erased_bytes(tmp_path) -> None:
    store = fl.FlashStore(tmp_path)
    store.stage_write(4, b"ab")
    assert store.staged() == b"\xff" * 4 + b"ab"
    store.stage_write(0, b"xy")
    assert fl.FlashStore(tmp_path).staged() == b"xy\xff\xffab"  # a new process sees what was staged
    with pytest.raises(fl.FlashError, match="passes"):
        store.stage_write(fl.SLOT_SIZE - 1, b"12")
    store.stage_erase()
    assert fl.FlashStore(tmp_path).staged() == b"" and not (tmp_path / fl.STAGING_NAME).exists()


def test_controller_reports_crc_of_a_staged_range() -> None:
    ctl, phone = controller()
    wire = Wire(ctl, phone)
    client = PhonelinkClient(wire, timeout_s=0.05, retries=0)
    client.ack(MsgType.FLASH_WRITE, struct.pack("<I", 0) + b"0123456789")
    reply = client.request(MsgType.FLASH_VERIFY, struct.pack("<II", 2, 4))
    assert pl.decode_verify(reply) == (4, zlib.crc32(b"2345"))
    reply = client.request(MsgType.FLASH_VERIFY, struct.pack("<II", 8, 100))  # past the end: what is there
    assert pl.decode_verify(reply) == (2, zlib.crc32(b"89"))
    with pytest.raises(Exception, match="BAD_LENGTH"):
        client.request(MsgType.FLASH_VERIFY, b"\x00\x00")


def test_deploy_writes_verifies_commits_reboots_and_reads_back() -> None:
    ctl, phone = controller()
    new = motion_set("new", 500, pages=9)
    engine = deployer(Wire(ctl, phone), new, {"name": "robot-a", "alarm_policy": "reduced"})
    result = engine.run()
    blocks = -(-len(engine.image) // BLOCK)
    assert (result.written, result.skipped, result.rewritten) == (blocks, 0, 0)
    assert result.committed and result.rebooted and result.verified
    assert ctl.motion_set.name == "new" and sorted(ctl.motion_set.pages) == list(range(1, 10))
    assert json.loads(ctl.flash.sections[dp.SECTION_CONFIG]) == {"alarm_policy": "reduced", "name": "robot-a"}
    assert json.loads(fl.motion_text(ctl.flash.sections[fl.SECTION_MOTION])) == to_document(new)


def test_interrupted_deploy_resumes_and_rewrites_a_corrupted_staged_block(tmp_path) -> None:
    ctl, phone = controller(str(tmp_path))
    new = motion_set("new", 600, pages=8)
    with pytest.raises(DeviceLost, match=r"device lost at block 8/\d+ \(cable pulled\); run the same command again"):
        deployer(Wire(ctl, phone, cut_after_writes=7), new).run()
    assert ctl.motion_set.name == "factory"  # nothing committed
    staging = tmp_path / fl.STAGING_NAME
    data = bytearray(staging.read_bytes())
    assert len(data) == 7 * BLOCK
    data[2 * BLOCK + 5] ^= 0x40  # a torn write in block 3 (index 2)
    staging.write_bytes(bytes(data))
    ctl, phone = controller(str(tmp_path))  # the controller restarts: staging is still there
    assert ctl.motion_set.name == "factory"
    engine = deployer(Wire(ctl, phone), new)
    plan = engine.plan()
    assert not plan.erase and plan.staged_ok[:7] == [True, True, False, True, True, True, True]
    result = engine.run()
    assert (result.skipped, result.written) == (6, plan.blocks - 6) and result.verified
    assert ctl.motion_set.name == "new"
    assert not staging.exists()  # committed: staging erased


def test_block_corrupted_behind_the_fcs_is_found_at_verify_and_rewritten() -> None:
    ctl, phone = controller()
    seen: list[int] = []

    def corrupt_third_block_once(frame: bytes) -> bytes:
        msgs = pl.MessageParser().feed(frame)
        if len(msgs) == 1 and msgs[0].type == MsgType.FLASH_WRITE:
            offset = struct.unpack_from("<I", msgs[0].payload)[0]
            if offset == 2 * BLOCK and offset not in seen:
                seen.append(offset)
                bad = bytearray(msgs[0].payload)
                bad[10] ^= 0xFF
                return pl.Message(MsgType.FLASH_WRITE, msgs[0].seq, bytes(bad)).encode()
        return frame

    result = deployer(Wire(ctl, phone, mangle=corrupt_third_block_once), motion_set("new", 450)).run()
    assert seen == [2 * BLOCK] and result.rewritten == 1 and result.verified
    assert ctl.motion_set.name == "new"


def test_staging_longer_than_the_image_is_erased_first() -> None:
    ctl, phone = controller()
    client = PhonelinkClient(Wire(ctl, phone), timeout_s=0.05, retries=0)
    client.ack(MsgType.FLASH_WRITE, struct.pack("<I", 60000) + b"left over")
    engine = deployer(Wire(ctl, phone), motion_set("new", 470))
    assert engine.plan().erase
    assert engine.run().verified and ctl.motion_set.name == "new"


def test_wrong_device_is_refused_before_anything_is_written() -> None:
    ctl, phone = controller(name="someone-elses-board")
    with pytest.raises(dp.WrongDevice, match="not a maslam controller"):
        deployer(Wire(ctl, phone), motion_set("new", 500)).run()
    ctl, phone = controller()
    with pytest.raises(dp.WrongDevice, match="expected 'robot-7'"):
        deployer(Wire(ctl, phone), motion_set("new", 500), expect_name="robot-7").run()
    with pytest.raises(dp.WrongDevice, match=r"joint\(s\) \[19, 20\]"):
        deployer(Wire(ctl, phone), motion_set("new", 500), joints=[*JOINTS, 19, 20]).run()
    assert ctl.flash.staged() == b"" and ctl.motion_set.name == "factory"


def test_silent_port_is_no_device_with_a_hint() -> None:
    tool_end, other = pty_pair("tool", "nobody")
    try:
        with PhonelinkClient.open(other.path, timeout_s=0.02, retries=1) as client:
            sections = dp.image_sections(motion_set("new", 500))
            engine = dp.FlashDeployer(client, dp.build_image(sections), sections, port_name=other.path)
            with pytest.raises(dp.NoDevice, match="maslam controller --pty") as err:
                engine.run()
        assert err.value.exit_code == dp.NoDevice.exit_code
        assert client.counters.timeouts == 2  # the first try and one retry
    finally:
        tool_end.close()
        other.close()


@pytest.mark.parametrize("doc, match", [
    ([], "JSON object"), ({"colour": "red"}, "unknown key 'colour'"), ({"tick_us": "8"}, "must be int"),
    ({"alarm_policy": "explode"}, "alarm_policy"), ({"offsets": {"1": 5000}}, r"offsets\['1'\]"),
])
def test_controller_config_is_validated(doc, match) -> None:
    with pytest.raises(ValueError, match=match):
        dp.check_config(doc, "cfg.json")


def test_cli_reports_bad_input_no_device_and_dry_run(tmp_path, capsys, monkeypatch) -> None:
    monkeypatch.setenv("MASLAM_RUNTIME_DIR", str(tmp_path / "rt"))  # no emulator announced here
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "maslam-motion", "version": 1, "pages": 3}')
    assert main(["deploy", str(bad), "--port", "/dev/null"]) == 2
    assert str(bad) in capsys.readouterr().err
    assert main(["deploy"]) == 2
    assert "nothing to deploy" in capsys.readouterr().err
    assert main(["deploy", "--block-size", "2000", "x.json"]) == 2
    good = tmp_path / "good.json"
    good.write_text(json.dumps(to_document(motion_set("good", 500))))
    cfg = tmp_path / "cfg.json"
    cfg.write_text('{"nmae": "x"}')
    assert main(["deploy", str(good), "--config", str(cfg)]) == 2
    assert "unknown key 'nmae'" in capsys.readouterr().err
    code = main(["deploy", str(good), "--port", "auto"])
    err = capsys.readouterr().err
    if code != dp.NoDevice.exit_code:  # a USB serial adapter on this machine: auto found something to try
        pytest.skip("a serial adapter is present; the no-device path cannot be shown here")
    assert "maslam controller --pty" in err
    assert main(["deploy", str(good), "--dry-run", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "motion set 'good', 6 pages" in out and "nothing was checked" in out
    assert main(["deploy", str(good), "--port", str(tmp_path / "no-such-tty")]) == dp.NoDevice.exit_code
    assert "cannot open" in capsys.readouterr().err


DATA = MTN or Path("/nonexistent")


@pytest.mark.parametrize("name", ["bio_prm_humanoidtypea_v101.mtn", "bio_prm_humanoidtypea_v100.mtn"])
def test_roboplus_files_convert_to_the_project_format(name) -> None:
    from firmware_emu.motion.loader import load_motion_file
    from firmware_emu.motion.project_format import parse_project

    if not (DATA / name).is_file():
        pytest.skip(f"{name} not in shared/data")
    ms, _ = load_motion_file(DATA / name)
    sections = dp.image_sections(ms)
    again, _ = parse_project(fl.motion_text(sections[fl.SECTION_MOTION]), "section")
    assert again.pages == ms.pages and again.commands == ms.commands and again.joints == ms.joints
    ctl, phone = controller()  # a whole RoboPlus set (~340 KB as JSON) fits the 64 KB slot compressed
    assert deployer(Wire(ctl, phone), ms).run().verified
    assert ctl.motion_set.pages == ms.pages and ctl.motion_set.name == ms.name


def test_motion512_with_mx_positions_is_refused_clearly() -> None:
    from firmware_emu.motion.loader import load_motion_file

    if not (DATA / "darwin_motion_4096.bin").is_file():
        pytest.skip("darwin_motion_4096.bin not in shared/data")
    ms, _ = load_motion_file(DATA / "darwin_motion_4096.bin")
    with pytest.raises(ValueError, match="0..4095"):
        dp.image_sections(ms)


def test_client_pairs_replies_by_seq_keeps_events_and_raises_device_errors() -> None:
    from bridge.controller_client import Refused

    device, tool = pty_pair("device", "tool")
    try:
        with PhonelinkClient.open(tool.path, timeout_s=0.5, retries=0) as client:
            # queued before the requests: a late reply to an older request, an event, garbage, then the answers
            device.write(pl.ack(200, MsgType.FLASH_ERASE).encode() + pl.motion_done(1, 5, 0, 2).encode() + b"\x00\x01"
                         + pl.ack(1, MsgType.FLASH_ERASE).encode()
                         + pl.error(2, MsgType.FLASH_COMMIT, pl.ErrorCode.FLASH, "CRC mismatch").encode())
            client.ack(MsgType.FLASH_ERASE)
            assert client.counters.stale_replies == 1 and [e.type for e in client.events] == [MsgType.MOTION_DONE]
            with pytest.raises(Refused, match="FLASH_COMMIT refused: FLASH \\(CRC mismatch\\)"):
                client.request(MsgType.FLASH_COMMIT)
            parser, sent = pl.MessageParser(), []
            for _ in range(100):
                sent += parser.feed(device.read(timeout=0.01))
                if len(sent) >= 2:
                    break
            assert [(m.type, m.seq) for m in sent] == [(MsgType.FLASH_ERASE, 1), (MsgType.FLASH_COMMIT, 2)]
    finally:
        device.close()
        tool.close()


class BusWire:
    """A bare servo bus as the deploy tool's port: Dynamixel packets are answered, phonelink is not understood."""

    def __init__(self) -> None:
        self.bus, self.out = ServoBus.humanoid(), bytearray()

    def write(self, data: bytes) -> int:
        self.out += self.bus.feed(data)
        return len(data)

    def read(self, size: int = -1) -> bytes:
        size = len(self.out) if size < 0 else size
        data = bytes(self.out[:size])
        del self.out[:size]
        return data

    @property
    def in_waiting(self) -> int:
        return len(self.out)

    def close(self) -> None:
        pass


def test_bare_servo_bus_is_told_apart_from_a_controller() -> None:
    sections = dp.image_sections(motion_set("new", 500))
    engine = dp.FlashDeployer(PhonelinkClient(BusWire(), timeout_s=0.02, retries=0), dp.build_image(sections),
                              sections, port_name="/dev/ttyUSB0")
    with pytest.raises(dp.WrongDevice, match="bare servo bus .*--servo-config") as err:
        engine.run()
    assert err.value.exit_code == dp.WrongDevice.exit_code


def test_controller_without_range_verify_is_erased_and_written_from_the_start() -> None:
    ctl, phone = controller()

    def old_firmware(frame: bytes) -> bytes:  # an 8-byte VERIFY reaches it as a payload it rejects (BAD_LENGTH)
        msgs = pl.MessageParser().feed(frame)
        if len(msgs) == 1 and msgs[0].type == MsgType.FLASH_VERIFY and len(msgs[0].payload) == 8:
            return pl.Message(MsgType.FLASH_VERIFY, msgs[0].seq, b"\x00\x00\x00").encode()
        return frame

    new = motion_set("new", 510)
    with pytest.raises(DeviceLost, match="device lost at block 4/"):
        deployer(Wire(ctl, phone, cut_after_writes=3), new).run()
    engine = deployer(Wire(ctl, phone, mangle=old_firmware), new)
    assert engine.plan().erase
    result = engine.run()
    assert result.skipped == 0 and result.written == engine.plan().blocks and ctl.motion_set.name == "new"


def test_motion_section_may_be_plain_or_compressed_json() -> None:
    text = json.dumps(to_document(motion_set("x", 500)))
    assert fl.motion_text(text.encode()) == text
    assert fl.motion_text(zlib.compress(text.encode())) == text
    with pytest.raises(fl.FlashError, match="neither JSON nor zlib"):
        fl.motion_text(b"\x00garbage")
    ctl, phone = controller()
    client = PhonelinkClient(Wire(ctl, phone), timeout_s=0.05, retries=0)
    bad = fl.encode_image({fl.SECTION_MOTION: b"\x78garbage"}, 0)
    client.ack(MsgType.FLASH_WRITE, struct.pack("<I", 0) + bad)
    with pytest.raises(Exception, match="FLASH .*neither JSON nor zlib"):
        client.ack(MsgType.FLASH_COMMIT, struct.pack("<I", zlib.crc32(bad)))
    assert ctl.motion_set.name == "factory"


def test_loopback_port_is_no_device_not_a_controller_or_a_bus() -> None:
    import serial

    sections = dp.image_sections(motion_set("new", 500))
    loop = serial.serial_for_url("loop://", timeout=0)
    client = PhonelinkClient(loop, timeout_s=0.02, retries=0)
    with pytest.raises(dp.NoDevice, match="no controller answered HELLO"):
        dp.FlashDeployer(client, dp.build_image(sections), sections, port_name="loop://").run()
    assert client.counters.echoes == 1
    loop.close()
