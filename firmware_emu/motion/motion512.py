"""ROBOTIS "Motion512" binary motion files: 256 pages of 512 bytes, as DARwIn-OP and CM-class boards store them.

Each page carries a checksum byte chosen so that its 512 bytes sum to 0xFF; a page that fails is corrupt and is
reported by number (and refused unless the caller asks to skip bad pages), because playing a corrupt page moves
joints to arbitrary positions. Layout: docs/motion-format.md.
"""

from __future__ import annotations

import struct

from bridge.limits import capped

from .model import MAX_STEPS_PER_PAGE, MotionFormatError, MotionPage, MotionSet, MotionStep

PAGE_SIZE = 512
PAGE_COUNT = 256
FILE_SIZE = PAGE_SIZE * PAGE_COUNT
HEADER_SIZE = 64
STEP_SIZE = 64
SLOTS = 31  # positions per step, index = servo ID
PAGE_SUM = 0xFF
NOT_DRIVEN = 0x4000
TORQUE_OFF = 0x2000
SPEED_ONE = 32  # speed byte for rate 1.0
SCHEDULE_SPEED_BASED, SCHEDULE_TIME_BASED = 0x00, 0x0A
_POSITIONS = struct.Struct(f"<{SLOTS}H")
# header offsets
_NAME_END, _REPEAT, _SCHEDULE, _STEPS, _SPEED, _ACCEL, _NEXT, _EXIT, _CHECKSUM, _SLOPES = (
    14, 15, 16, 20, 22, 24, 25, 26, 31, 32)


def page_sum(page: bytes) -> int:
    return sum(page) & 0xFF


def checksum_byte(page: bytes) -> int:
    """The checksum byte (offset 31) that makes `page` sum to 0xFF, whatever byte 31 holds now."""
    rest = (sum(page) - page[_CHECKSUM]) & 0xFF
    return (PAGE_SUM - rest) & 0xFF


def looks_like_motion512(data: bytes) -> bool:
    return len(data) == FILE_SIZE


def bad_pages(data: bytes) -> list[tuple[int, int]]:
    """(page number, byte sum) of every page 1..255 whose bytes do not sum to 0xFF."""
    out = []
    for number in range(1, PAGE_COUNT):
        page = data[number * PAGE_SIZE:(number + 1) * PAGE_SIZE]
        total = page_sum(page)
        if total != PAGE_SUM:
            out.append((number, total))
    return out


def parse_motion512(data: bytes, source: str = "<bytes>", name: str = "",
                    skip_bad_pages: bool = False) -> tuple[MotionSet, list[str]]:
    if len(data) != FILE_SIZE:
        raise MotionFormatError(f"{len(data)} bytes; a Motion512 file is {PAGE_COUNT} pages x {PAGE_SIZE} = "
                                f"{FILE_SIZE} bytes", file=source)
    warnings: list[str] = []
    corrupt = bad_pages(data)
    if corrupt:
        listing = capped([f"{n} (sum 0x{s:02X})" for n, s in corrupt])
        what = f"page checksum wrong on {len(corrupt)} page(s): {listing}; each page must sum to 0x{PAGE_SUM:02X}"
        if not skip_bad_pages:
            raise MotionFormatError(what, file=source)
        warnings.append(what + "; those pages skipped")
    skip = {n for n, _ in corrupt}
    raw_pages = {}
    for number in range(1, PAGE_COUNT):
        if number in skip:
            continue
        page = data[number * PAGE_SIZE:(number + 1) * PAGE_SIZE]
        parsed = _parse_page(number, page, source, warnings)
        if parsed is not None:
            raw_pages[number] = parsed
    joints = sorted({joint for page in raw_pages.values() for step in page[1] for joint, value in step[0].items()
                     if value != 0})
    position_max = 4095 if any(v > 1023 for p in raw_pages.values() for s in p[1] for v in s[0].values()) else 1023
    pages = {}
    for number, (header, steps) in raw_pages.items():
        built = [MotionStep({j: v for j, v in positions.items() if j in joints}, pause=pause, time=time,
                            torque_off=frozenset(j for j in off if j in joints))
                 for positions, off, pause, time in steps]
        compliance = {j: level for j, level in header["compliance"].items() if j in joints}
        bad_level = [j for j, level in compliance.items() if not 1 <= level <= 7]
        if bad_level:
            raise MotionFormatError(f"slope nibble {compliance[bad_level[0]]} for joint {bad_level[0]} is not a "
                                    f"compliance level 1..7", file=source, page=number)
        pages[number] = MotionPage(number, built, name=header["name"], next=header["next"], exit=header["exit"],
                                   repeat=header["repeat"], speed_rate=header["speed"] / SPEED_ONE,
                                   accel=header["accel"], compliance=compliance)
    motion_set = MotionSet(name=name, joints=joints, pages=pages, position_max=position_max, source=source,
                           page_blocks=PAGE_COUNT - 1)
    motion_set.validate()
    warnings.extend(motion_set.dangling_links())
    return motion_set, warnings


def _parse_page(number: int, page: bytes, source: str, warnings: list[str]):
    step_count = page[_STEPS]
    if step_count == 0:
        return None
    if step_count > MAX_STEPS_PER_PAGE:
        raise MotionFormatError(f"step count {step_count} at offset {_STEPS}; at most {MAX_STEPS_PER_PAGE}",
                                file=source, page=number)
    if page[_REPEAT] == 0:
        raise MotionFormatError(f"repeat 0 (offset {_REPEAT}) on a page with {step_count} steps", file=source,
                                page=number)
    if page[_SPEED] == 0:
        raise MotionFormatError(f"speed 0 (offset {_SPEED}) on a page with steps", file=source, page=number)
    if page[_SCHEDULE] != SCHEDULE_TIME_BASED:
        warnings.append(f"page {number}: schedule 0x{page[_SCHEDULE]:02X} is not time-based (0x0A); "
                        f"its step times are played as times")
    name = page[:_NAME_END].split(b"\0", 1)[0].decode("latin-1").strip()
    compliance = {}
    for joint in range(1, SLOTS):
        slope = page[_SLOPES + joint]
        cw, ccw = slope >> 4, slope & 0x0F
        if cw != ccw:
            warnings.append(f"page {number}: joint {joint} CW slope level {cw} != CCW {ccw}; using CW")
        compliance[joint] = cw
    header = {"name": name, "repeat": page[_REPEAT], "speed": page[_SPEED], "accel": page[_ACCEL],
              "next": page[_NEXT], "exit": page[_EXIT], "compliance": compliance}
    steps = []
    for index in range(step_count):
        base = HEADER_SIZE + index * STEP_SIZE
        values = _POSITIONS.unpack_from(page, base)
        positions, torque_off = {}, set()
        for joint in range(1, SLOTS):
            value = values[joint]
            if value & NOT_DRIVEN:
                continue
            if value & TORQUE_OFF:
                torque_off.add(joint)
            position = value & ~(NOT_DRIVEN | TORQUE_OFF)
            if position > 4095:
                raise MotionFormatError(f"position 0x{value:04X} of joint {joint} is out of range", file=source,
                                        page=number, step=index + 1)
            positions[joint] = position
        steps.append((positions, torque_off, page[base + 62], page[base + 63]))
    return header, steps
