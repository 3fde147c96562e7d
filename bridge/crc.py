"""CRC-16/X-25 (the IrDA FCS): reflected CCITT polynomial 0x8408, init 0xFFFF, final complement.

Check value: `x25(b"123456789") == 0x906E`. Running the register (without the final complement) over data plus
its FCS, low byte first, leaves the residue 0xF0B8 (IrLAP spec; Linux `include/net/irda/crc.h` GOOD_FCS).
"""

from __future__ import annotations

import binascii

INIT = 0xFFFF
GOOD_RESIDUE = 0xF0B8


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        reg = byte
        for _ in range(8):
            reg = (reg >> 1) ^ 0x8408 if reg & 1 else reg >> 1
        table.append(reg)
    return tuple(table)


TABLE = _make_table()


#: Each byte with its bits in reverse order.
REVERSED = bytes(int(f"{b:08b}"[::-1], 2) for b in range(256))


def update_bytewise(reg: int, data: bytes) -> int:
    """`update` one table step per byte: the definition (tests hold `update` to it)."""
    table = TABLE
    for byte in data:
        reg = (reg >> 8) ^ table[(reg ^ byte) & 0xFF]
    return reg


def update(reg: int, data: bytes) -> int:
    """Advance the raw CRC register over `data` (no final complement).

    The reflected register is the bit-reversed register of the same polynomial run MSB first over bit-reversed
    bytes, which is `binascii.crc_hqx` (CRC-CCITT, 0x1021, in C): every frame and phonelink message is checked
    twice, and a byte at a time in Python was most of that.
    """
    rev = REVERSED
    reg = (rev[reg & 0xFF] << 8) | rev[reg >> 8]
    reg = binascii.crc_hqx(bytes(data).translate(rev), reg)
    return (rev[reg & 0xFF] << 8) | rev[reg >> 8]


def x25(data: bytes) -> int:
    """The X-25 FCS of `data` as an integer (send it low byte first)."""
    return update(INIT, data) ^ 0xFFFF


def residue_ok(data_with_fcs: bytes) -> bool:
    return update(INIT, data_with_fcs) == GOOD_RESIDUE
