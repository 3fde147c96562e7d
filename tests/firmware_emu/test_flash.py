"""Flash image format, A/B slots, atomic commit, CRC-checked boot."""

from __future__ import annotations

import os

import pytest

from firmware_emu import flash as fl


def test_image_round_trip_and_corruption_is_located() -> None:
    image = fl.encode_image({"a": b"123", "motion_set": b"{}"}, generation=7)
    assert fl.decode_image(image) == (7, {"a": b"123", "motion_set": b"{}"})
    flipped = bytearray(image)
    flipped[20] ^= 1  # inside the payload
    with pytest.raises(fl.FlashError, match="CRC mismatch"):
        fl.decode_image(bytes(flipped), "slot A")
    with pytest.raises(fl.FlashError, match="bad magic"):
        fl.decode_image(b"XXXX" + image[4:])
    with pytest.raises(fl.FlashError, match="shorter than a header"):
        fl.decode_image(image[:5])
    with pytest.raises(fl.FlashError, match="does not match the image size"):
        fl.decode_image(image[:-1])


def test_commits_alternate_slots_and_boot_takes_newest_valid(tmp_path) -> None:
    store = fl.FlashStore(tmp_path)
    assert store.boot().slot is None
    assert store.commit({"x": b"1"}).slot == 0
    assert store.commit({"x": b"2"}).slot == 1
    assert store.commit({"x": b"3"}).slot == 0
    again = fl.FlashStore(tmp_path)
    report = again.boot()
    assert (report.slot, report.generation, again.sections) == (0, 3, {"x": b"3"})
    # A torn/corrupt newest slot: boot falls back to the older good one and says why.
    data = bytearray(store.slot_path(0).read_bytes())
    data[-1] ^= 0xFF
    store.slot_path(0).write_bytes(bytes(data))
    report = fl.FlashStore(tmp_path).boot()
    assert report.slot == 1 and report.generation == 2 and "CRC" in report.rejected[0]
    assert not [p for p in os.listdir(tmp_path) if p.endswith(".tmp")]


def test_failed_write_leaves_old_image(tmp_path, monkeypatch) -> None:
    store = fl.FlashStore(tmp_path)
    store.boot()
    store.commit({"x": b"good"})
    store.commit({"x": b"good2"})

    def crash(*_args: object) -> None:
        raise OSError("power cut")

    monkeypatch.setattr(fl.os, "replace", crash)
    with pytest.raises(OSError, match="power cut"):
        store.commit({"x": b"new"})
    monkeypatch.undo()
    fresh = fl.FlashStore(tmp_path)
    fresh.boot()
    assert fresh.sections == {"x": b"good2"}
    assert not [p for p in os.listdir(tmp_path) if p.endswith(".tmp")]


def test_memory_flash_and_servo_records() -> None:
    store = fl.FlashStore(None)
    store.boot()
    records = [(0, bytes(range(24))), (1, bytes(24))]
    store.update(**{fl.SECTION_SERVOS: fl.pack_servo_eeproms(records)})
    assert fl.unpack_servo_eeproms(store.sections[fl.SECTION_SERVOS]) == records
    assert store.boot().generation == 1
    with pytest.raises(fl.FlashError, match="whole number"):
        fl.unpack_servo_eeproms(b"\x00" * 7)
    with pytest.raises(fl.FlashError, match="exceeds"):
        fl.encode_image({"big": bytes(fl.SLOT_SIZE)}, 1)
