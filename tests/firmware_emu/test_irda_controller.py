"""The whole phone -> IrDA -> MCP2150 -> controller path, with the real controller firmware emulator (when present)."""

from __future__ import annotations

import pytest

from bridge import phonelink as pl
from bridge.irda.faults import WireFaults
from bridge.irda.link import IrdaPair
from world.clock import VirtualClock

controller_mod = pytest.importorskip("firmware_emu.controller")


def test_phone_talks_to_the_controller_through_a_noisy_infrared_link(tmp_path):
    from firmware_emu.bus import LocalBusPort, ServoBus
    from firmware_emu.motion.project_format import load_project
    from firmware_emu.servo import AX12
    from motions import default_motion_path

    motion_set, _ = load_project(default_motion_path())
    bus = ServoBus([AX12(i) for i in range(1, 19)])
    faults = WireFaults(seed=2, ber=1e-3)
    pair = IrdaPair(seed=1, faults=faults)
    try:
        controller = controller_mod.Controller(motion_set, LocalBusPort(bus), pair.host, state_dir=str(tmp_path))
        clock = VirtualClock()
        clock.every(1000, lambda: pair.pump(clock.now_us))

        def tick() -> None:
            controller.tick(clock.now_us)
            bus.advance(8000)

        clock.every(8000, tick)
        page = motion_set.commands["forward"]
        for msg in (pl.hello(1), pl.status(2), pl.play(3, page, 2), pl.Message(0x33, 4),
                    pl.Message(pl.MsgType.PLAY, 5, b"\x01")):
            pair.phone.send(msg.encode())  # queued until the link is up
        got: list[pl.Message] = []
        while not any(m.type == pl.MsgType.MOTION_DONE for m in got) and clock.now_us < 60_000_000:
            clock.run_until(clock.now_us + 100_000)
            got += pair.phone.messages()
        by_seq = {m.seq: m for m in got if m.type != pl.MsgType.MOTION_DONE}
        assert pl.decode_identity(by_seq[1]).joints == 18
        assert by_seq[2].type == pl.MsgType.STATUS_REPLY and not pl.decode_status(by_seq[2]).alarm_active
        assert pl.decode_ack(by_seq[3]) == pl.MsgType.PLAY
        assert pl.decode_error(by_seq[4]).code == pl.ErrorCode.UNKNOWN_TYPE
        assert pl.decode_error(by_seq[5]).code == pl.ErrorCode.BAD_LENGTH
        (done,) = [m for m in got if m.type == pl.MsgType.MOTION_DONE]
        assert pl.decode_motion_done(done).page == page
        assert faults.counters.bits_flipped > 0 and pair.phone.counters.link_lost == 0
    finally:
        pair.close()
