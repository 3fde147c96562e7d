"""The MCP2150's host UART as the controller sees it: CTS, carrier detect, bursts, pacing."""

from __future__ import annotations

import pytest

from bridge.irda.mcp2150 import DATA_SIZE, HostUart


def test_writes_while_link_down_are_dropped_and_counted():
    uart = HostUart()
    assert uart.dsr and not uart.cd
    assert uart.write(b"hello") == 5  # a UART takes the bytes; the chip throws them away
    assert uart.counters.host_dropped_link_down == 5 and uart.pending_for_ir == 0


def test_cd_change_calls_back_and_clears_the_buffer():
    uart = HostUart()
    seen = []
    uart.on_cd_change = seen.append
    uart.set_cd(True)
    uart.write(b"abc")
    assert uart.pending_for_ir == 3
    uart.set_cd(True)  # no change, no call
    uart.set_cd(False)
    assert seen == [True, False] and uart.pending_for_ir == 0


def test_cts_drops_when_less_than_a_packet_fits_and_overrun_is_counted():
    uart = HostUart(tx_capacity=128)
    uart.set_cd(True)
    uart.write(bytes(64))
    assert uart.cts
    uart.write(bytes(1))
    assert not uart.cts
    uart.write(bytes(100))
    assert uart.counters.host_overrun == 37 and uart.pending_for_ir == 128
    assert uart.take_for_ir(64) == bytes(64) and uart.cts


def test_received_data_comes_in_bursts_of_at_most_a_packet():
    uart = HostUart()
    uart.deliver(bytes(range(150)))
    assert uart.in_waiting == 150 and uart.counters.bursts_out == 3
    assert uart.read(10) == bytes(range(10))
    assert uart.read() == bytes(range(10, 150))
    assert uart.counters.host_bytes_out == 150


def test_paced_delivery_follows_the_uart_baud_rate():
    uart = HostUart(uart_baud=9600, paced=True)
    uart.deliver(bytes(DATA_SIZE), now_us=0)
    uart.advance(10_000)  # 9600 baud: one byte per 1042 us
    assert uart.read() == bytes(9)
    uart.advance(66_667)
    assert len(uart.read()) == DATA_SIZE - 9


def test_uart_baud_must_be_one_the_pins_select():
    with pytest.raises(ValueError, match="9600, 19200, 57600, 115200"):
        HostUart(uart_baud=38400)


def test_paced_controller_writes_reach_the_chip_at_the_uart_rate_and_count_against_cts():
    uart = HostUart(tx_capacity=128, uart_baud=9600, paced=True)
    uart.set_cd(True)
    uart.advance(0)
    uart.write(bytes(100))
    assert uart.pending_for_ir == 0 and not uart.cts  # in the UART shift register, but already using the buffer
    uart.advance(52_084)  # 50 bytes at 9600 baud
    assert uart.pending_for_ir == 50
    uart.advance(200_000)
    assert uart.take_for_ir(64) == bytes(64) and uart.cts
    uart.write(bytes(10))
    uart.set_cd(False)
    uart.advance(400_000)
    assert uart.pending_for_ir == 0  # lost with the link

