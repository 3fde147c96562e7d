"""The controller's persistent flash: named sections (servo EEPROMs, motion set) in two A/B image slots.

Why two slots and a CRC: a power cut (or a killed process) during a write must never leave the controller
without a bootable image. A new image always goes to the slot NOT holding the newest valid image, through a temp
file + fsync + os.replace (so a slot file is either its old content or the whole new one), and carries a
generation counter and a CRC-32; boot picks the valid slot with the highest generation and reports why any slot
was rejected.

Image layout (little endian):
    magic "MSLF" | format u8 (=1) | generation u32 | payload length u32 | payload | CRC-32 (zlib) of all before
    payload = repeated sections: name length u8 | name (ASCII) | data length u32 | data
"""

from __future__ import annotations

import logging
import os
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

from bridge.atomic_file import atomic_write
from bridge.errors import FileFormatError

log = logging.getLogger(__name__)

MAGIC = b"MSLF"
FORMAT = 1
HEAD = struct.Struct("<4sBII")
SLOT_NAMES = ("slot_a.img", "slot_b.img")
#: Blocks written by a deploy tool before COMMIT (the erased area a real board stages into; survives a reboot, so an
#: interrupted deploy can resume by checking what is already there).
STAGING_NAME = "staging.img"
#: Flash geometry reported to deploy tools (IDENTITY): an ATmega128-class board with a serial flash for motions.
PAGE_SIZE = 256
SLOT_SIZE = 64 * 1024
MAX_IMAGE = SLOT_SIZE

SECTION_SERVOS = "servo_eeprom"  # (id byte + 24 EEPROM bytes) per servo, in bus order
SECTION_MOTION = "motion_set"  # the motion set as project-format JSON (UTF-8), plain or zlib-compressed


class FlashError(FileFormatError):
    """An image that cannot be decoded: says which slot/offset and what is wrong."""


def encode_image(sections: dict[str, bytes], generation: int) -> bytes:
    payload = bytearray()
    for name, data in sections.items():
        raw = name.encode("ascii")
        if not 0 < len(raw) < 256:
            raise FlashError(f"section name {name!r} must be 1..255 ASCII characters")
        payload += bytes((len(raw),)) + raw + struct.pack("<I", len(data)) + bytes(data)
    body = HEAD.pack(MAGIC, FORMAT, generation & 0xFFFFFFFF, len(payload)) + payload
    image = body + struct.pack("<I", zlib.crc32(body))
    if len(image) > MAX_IMAGE:
        raise FlashError(f"image of {len(image)} bytes exceeds the {MAX_IMAGE}-byte slot")
    return image


def decode_image(image: bytes, where: str = "image") -> tuple[int, dict[str, bytes]]:
    """(generation, sections) of a valid image; FlashError saying what is wrong otherwise."""
    if len(image) < HEAD.size + 4:
        raise FlashError(f"{where}: {len(image)} bytes is shorter than a header")
    magic, fmt, generation, length = HEAD.unpack_from(image)
    if magic != MAGIC:
        raise FlashError(f"{where}: bad magic {magic!r} at offset 0")
    if fmt != FORMAT:
        raise FlashError(f"{where}: format {fmt} is not {FORMAT}")
    if HEAD.size + length + 4 != len(image):
        raise FlashError(f"{where}: payload length {length} does not match the image size {len(image)}")
    (stored,) = struct.unpack_from("<I", image, len(image) - 4)
    if zlib.crc32(image[:-4]) != stored:
        raise FlashError(f"{where}: CRC mismatch (stored {stored:08x}, computed {zlib.crc32(image[:-4]):08x})")
    sections: dict[str, bytes] = {}
    pos, end = HEAD.size, HEAD.size + length
    while pos < end:
        n = image[pos]
        name_end = pos + 1 + n
        if name_end + 4 > end:
            raise FlashError(f"{where}: section header truncated at offset {pos}")
        name = image[pos + 1 : name_end].decode("ascii", "replace")
        (size,) = struct.unpack_from("<I", image, name_end)
        data_start = name_end + 4
        if data_start + size > end:
            raise FlashError(f"{where}: section {name!r} at offset {pos} runs past the payload")
        sections[name] = bytes(image[data_start : data_start + size])
        pos = data_start + size
    return generation, sections


@dataclass
class BootReport:
    slot: int | None  # 0 = A, 1 = B, None = no valid image (factory state)
    generation: int = 0
    rejected: dict[int, str] = field(default_factory=dict)  # slot -> reason


class FlashStore:
    """A/B flash in `state_dir` (created if missing; None = RAM only, lost at exit). `boot()` loads the newest
    valid image."""

    def __init__(self, state_dir: str | os.PathLike[str] | None) -> None:
        self.dir = Path(state_dir) if state_dir is not None else None
        if self.dir is not None:
            self.dir.mkdir(parents=True, exist_ok=True)
        self._ram: dict[int, bytes] = {}
        self._staging: bytearray | None = None  # cache of the staging area (loaded on first use)
        self.sections: dict[str, bytes] = {}
        self.report = BootReport(None)

    def slot_path(self, slot: int) -> Path:
        if self.dir is None:
            raise FlashError("this flash has no state directory")
        return self.dir / SLOT_NAMES[slot]

    def _read_slot(self, slot: int) -> bytes | None:
        if self.dir is None:
            return self._ram.get(slot)
        path = self.slot_path(slot)
        return path.read_bytes() if path.exists() else None

    def _write_slot(self, slot: int, image: bytes) -> None:
        if self.dir is None:
            self._ram[slot] = image
        else:
            atomic_write(self.slot_path(slot), image)

    def remove_stale_temporaries(self) -> list[str]:
        """Temporary files `atomic_write` left when the controller was killed mid-write (`.slot_b.img.*.tmp`):
        never a slot (those are only ever renamed into place whole), so removed at boot. Returns their names."""
        if self.dir is None:
            return []
        gone = []
        for name in (*SLOT_NAMES, STAGING_NAME):
            for tmp in self.dir.glob(f".{name}.*.tmp"):
                try:
                    tmp.unlink()
                except OSError as exc:  # pragma: no cover - a read-only state folder
                    log.warning("flash: cannot remove stale %s: %s", tmp.name, exc)
                    continue
                gone.append(tmp.name)
        if gone:
            log.info("flash: removed stale temporary file(s) %s", ", ".join(sorted(gone)))
        return gone

    def boot(self) -> BootReport:
        self.remove_stale_temporaries()
        best: tuple[int, int, dict[str, bytes]] | None = None
        rejected: dict[int, str] = {}
        for slot in (0, 1):
            try:
                image = self._read_slot(slot)
                if image is None:
                    continue
                generation, sections = decode_image(image, f"slot {'AB'[slot]}")
            except (FlashError, OSError) as exc:
                rejected[slot] = str(exc)
                log.warning("flash: %s", exc)
                continue
            if best is None or generation > best[0]:
                best = (generation, slot, sections)
        if best is None:
            self.sections = {}
            self.report = BootReport(None, 0, rejected)
        else:
            self.sections = best[2]
            self.report = BootReport(best[1], best[0], rejected)
        return self.report

    def active_image(self) -> bytes:
        if self.report.slot is None:
            return b""
        return self._read_slot(self.report.slot) or b""

    def commit(self, sections: dict[str, bytes]) -> BootReport:
        """Write `sections` as the next generation into the other slot, atomically; then it is the active one."""
        generation = self.report.generation + 1
        image = encode_image(sections, generation)
        return self.commit_image(image)

    def commit_image(self, image: bytes) -> BootReport:
        """Write a complete, valid image (e.g. received from a deploy tool) into the inactive slot."""
        generation, sections = decode_image(image, "deployed image")
        if generation <= self.report.generation:  # a deploy tool's image must still win at the next boot
            image = encode_image(sections, self.report.generation + 1)
            generation = self.report.generation + 1
        target = 1 if self.report.slot == 0 else 0
        self._write_slot(target, image)
        self.sections = sections
        self.report = BootReport(target, generation, {})
        return self.report

    # ------------------------------------------------------------------------------------------ staging area
    def staged(self) -> bytes:
        """What deploy tools have written since the last erase (b"" when nothing)."""
        if self._staging is None:
            path = self.dir / STAGING_NAME if self.dir is not None else None
            self._staging = bytearray(path.read_bytes() if path is not None and path.exists() else b"")
        return bytes(self._staging)

    def stage_erase(self) -> None:
        self._staging = bytearray()
        if self.dir is not None:
            (self.dir / STAGING_NAME).unlink(missing_ok=True)

    def stage_write(self, offset: int, data: bytes) -> None:
        """Write one block into staging in place (not atomic: a torn block is what a deploy's CRC check finds)."""
        if offset < 0 or offset + len(data) > SLOT_SIZE:
            raise FlashError(f"staging write of {len(data)} bytes at {offset} passes the {SLOT_SIZE}-byte slot")
        self.staged()
        assert self._staging is not None
        start = min(offset, len(self._staging))
        chunk = b"\xff" * (offset - start) + bytes(data)  # erased flash reads FF
        self._staging[start : offset + len(data)] = chunk
        if self.dir is not None:
            fd = os.open(self.dir / STAGING_NAME, os.O_WRONLY | os.O_CREAT, 0o644)
            try:  # no fsync: a killed process loses nothing, and a torn block is found by its CRC anyway
                os.pwrite(fd, chunk, start)
            finally:
                os.close(fd)

    def update(self, **changes: bytes) -> BootReport:
        """Commit the current sections with some replaced (e.g. new servo EEPROMs)."""
        sections = dict(self.sections)
        sections.update(changes)
        return self.commit(sections)


def motion_text(data: bytes) -> str:
    """The project JSON held by a motion_set section. Deploy tools store it zlib-compressed (a full RoboPlus set is
    ~330 KB of JSON but ~21 KB compressed, so it fits a slot); plain JSON (starting with `{`) is accepted too."""
    if data[:1] != b"{":
        try:
            data = zlib.decompress(data)
        except zlib.error as exc:
            raise FlashError(f"motion_set section of {len(data)} bytes is neither JSON nor zlib data ({exc})") from None
    return data.decode("utf-8")


def pack_servo_eeproms(eeproms: list[tuple[int, bytes]]) -> bytes:
    """(bus index, 24-byte EEPROM) pairs → section data; the index says which chain position the image is for."""
    return b"".join(bytes((index,)) + data for index, data in eeproms)


def unpack_servo_eeproms(data: bytes, size: int = 24) -> list[tuple[int, bytes]]:
    if len(data) % (size + 1):
        raise FlashError(f"servo EEPROM section of {len(data)} bytes is not a whole number of {size + 1}-byte records")
    return [(data[i], data[i + 1 : i + 1 + size]) for i in range(0, len(data), size + 1)]
