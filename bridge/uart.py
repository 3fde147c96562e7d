"""Asynchronous serial line timing: what a byte costs on a UART wire (start bit, 8 data bits, stop bit).

One home for the figure every paced link uses: the servo bus at 1 Mbps, the IrDA SIR line at 9600 bps and up.
"""

from __future__ import annotations

BITS_PER_BYTE = 10  # 8N1: start, 8 data, stop
US_PER_S = 1_000_000


def wire_time_us(n_bytes: int, baud: int) -> int:
    """Whole microseconds to send `n_bytes` at `baud`, rounded up (the line is busy until the last stop bit)."""
    return (n_bytes * BITS_PER_BYTE * US_PER_S + baud - 1) // baud
