"""The phone <-> MCP2150 link end to end over a real pty pair, pumped in virtual time."""

from __future__ import annotations

import pytest

from bridge import phonelink
from bridge.irda.link import Mcp2150Link, PhoneLink
from bridge.ports import pty_pair


@pytest.fixture
def wires():
    a, b = pty_pair("phone", "mcp2150")
    yield a, b
    a.close()
    b.close()


def run(phone, chip, start_us, end_us, step_us=1000):
    for t in range(start_us, end_us, step_us):
        phone.pump(t)
        chip.pump(t)


def test_messages_cross_both_ways_over_a_pty(wires):
    phone, chip = PhoneLink(wires[0]), Mcp2150Link(wires[1])
    run(phone, chip, 0, 2_000_000)
    assert phone.connected and chip.connected and chip.host.cd
    sent = [phonelink.play(i, page=10 + i, count=2) for i in range(5)]
    sent.append(phonelink.Message(phonelink.MsgType.FLASH_WRITE, 9, bytes(range(256)) * 2))
    for m in sent:
        phone.send(m.encode())
    run(phone, chip, 2_000_000, 4_000_000)
    got = phonelink.MessageParser().feed(chip.host.read())
    assert got == sent
    reply = phonelink.motion_done(3, page=12, result=phonelink.MotionResult.COMPLETED, steps=2)
    chip.host.write(reply.encode())
    run(phone, chip, 4_000_000, 5_000_000)
    assert phone.messages() == [reply]
