"""A PNG arena's structure is checked before OpenCV decodes it (world.arena._check_png_header): the fuzz campaign
found a 45-byte PNG with an invalid colour type that cost the decoder 3 s of CPU to refuse. Each broken kind is one
located line, before any decoding."""

from __future__ import annotations

import struct
import zlib

import cv2
import numpy as np
import pytest

from world.arena import ArenaFormatError, load_arena

FOUND_BY_FUZZ = bytes.fromhex("89504e470d0a1a0a0000000d494844520000000800000008087900acc016f44d40be00000049454e44"
                              "ae426082")


def _valid_png() -> bytes:
    rgb = np.full((8, 8, 3), 255, np.uint8)
    rgb[0] = 0
    rgb[4, 4] = (0, 255, 0)
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    assert ok
    return buf.tobytes()


def _chunks(data: bytes) -> list[tuple[bytes, bytes]]:
    out, pos = [], 8
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos:pos + 4])
        out.append((data[pos + 4:pos + 8], data[pos + 8:pos + 8 + length]))
        pos += 12 + length
    return out


def data_of(chunks: list[tuple[bytes, bytes]]) -> bytes:
    body = b"".join(struct.pack(">I", len(d)) + k + d + struct.pack(">I", zlib.crc32(k + d)) for k, d in chunks)
    return b"\x89PNG\r\n\x1a\n" + body


def test_the_valid_picture_loads(tmp_path):
    original, rebuilt = tmp_path / "original.png", tmp_path / "rebuilt.png"
    original.write_bytes(_valid_png())
    rebuilt.write_bytes(data_of(_chunks(_valid_png())))  # rebuilt chunk by chunk: the helper itself is right
    assert rebuilt.read_bytes() == original.read_bytes()
    assert load_arena(rebuilt).grid.size > 0


def _broken(kind: str) -> bytes:
    chunks = _chunks(_valid_png())
    if kind == "fuzz":
        return FOUND_BY_FUZZ
    if kind == "crc":
        data = bytearray(data_of(chunks))
        data[-20] ^= 0xFF  # inside the last IDAT
        return bytes(data)
    if kind == "no idat":
        return data_of([c for c in chunks if c[0] != b"IDAT"])
    if kind == "no iend":
        return data_of([c for c in chunks if c[0] != b"IEND"])
    if kind == "past the end":
        return data_of(chunks)[:-30]
    if kind == "depth":
        k, d = chunks[0]
        return data_of([(k, d[:8] + bytes([3]) + d[9:])] + chunks[1:])  # RGB at 3 bits a sample
    raise AssertionError(kind)


@pytest.mark.parametrize("kind, message", [
    ("fuzz", "colour type 121 with bit depth 8 is not a PNG format"),
    ("depth", "colour type 2 with bit depth 3"),
    ("crc", "CRC mismatch"),
    ("no idat", "no IDAT chunk before IEND"),
    ("no iend", "no IEND chunk"),
    ("past the end", "past the end of the file"),
])
def test_broken_pngs_are_one_located_line_before_decoding(tmp_path, kind, message):
    path = tmp_path / "broken.png"
    path.write_bytes(_broken(kind))
    with pytest.raises(ArenaFormatError, match=message) as err:
        load_arena(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)
