"""The world-link codec: every message kind round-trips, and bad bytes are a WireError saying what is wrong."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge import world_link as wl
from world.arena import load_arena
from world.render import render


def roundtrip(msg: wl.Message, seq: int = 7) -> wl.Message:
    got_seq, got = wl.decode(wl.encode(msg, seq))
    assert got_seq == seq
    assert type(got) is type(msg)
    return got


def test_every_kind_round_trips():
    grid = np.arange(16 * 16, dtype=np.uint8).reshape(16, 16)
    cases = [
        wl.Hello("alpha-1.b_c"),
        wl.Welcome(3, -42, 16, 16, 250, (375, 3625, 49152), 4, 235_000, 100),
        wl.Welcome(0, 7, 8, 12, 300, (0, 0, 0), 1, phone_khz=104_000, particles=50, policy="coordinated",
                   resampler="systematic", camera_height_m=0.25, camera_pitch_deg=21.5),
        wl.Refused("the mission is full (2 robots)"),
        wl.Deployed(5_000_008),
        wl.Joints(123_456, tuple(range(500, 518)), (1000, -20, 65535), (0, 0, 0)),
        wl.Torques(8000, tuple(float(i) / 4 for i in range(18))),
        wl.Accel(10_000, (-128, 0, 127)),
        wl.FrameRequest(0xFFFFFFFF),
        wl.Neighbours({"00:02:EE:00:00:02": 1.25, "00:02:EE:00:00:0A": 0.0}),
        wl.Report(2_000_000, True, grid, (1, 2, 3), {"commands_sent": 12, "frames_offered": 2 ** 40},
                  {"vision": 123_456_789, "filter": 0}),
        wl.Report(1, False, grid[:3, :5], None, {}, {}),
        wl.End(30_000_000),
        wl.Bye(),
    ]
    for msg in cases:
        got = roundtrip(msg)
        if isinstance(msg, wl.Report):
            assert np.array_equal(got.grid, msg.grid) and got.grid.dtype == np.uint8
            assert (got.t_us, got.final, got.target, got.stats, got.cycles) == \
                (msg.t_us, msg.final, msg.target, msg.stats, msg.cycles)
        else:
            assert got == msg


def test_joints_map_to_bus_positions_and_torques_from_body_dict():
    j = roundtrip(wl.Joints(0, tuple([512] * 18), (0, 0, 0), (0, 0, 0)))
    assert j.as_bus_positions() == [0] + [512] * 18  # index = servo id, like ServoBus.positions()
    t = wl.Torques.from_dict(0, {3: 0.5, 18: -1.5})
    assert t.torques_nm[2] == 0.5 and t.torques_nm[17] == -1.5 and sum(t.torques_nm) == -1.0


@pytest.mark.parametrize("encoding", list(wl.FrameEncoding))
def test_camera_frame_survives_both_encodings_exactly(encoding):
    arena = load_arena("arena1")
    x, y, th = arena.start_pose()
    image = render(arena, (x, y, 0.32, th, np.deg2rad(20), 0.0), [], np.random.default_rng(1))
    msg = roundtrip(wl.Frame.from_image(9, 66_667, image, encoding))
    assert msg.request_id == 9 and msg.encoding == encoding
    assert np.array_equal(msg.image(), image)
    if encoding == wl.FrameEncoding.PNG:
        assert len(msg.data) < image.nbytes * 0.8  # noisy sensor frames compress little


def test_frame_of_the_wrong_shape_is_refused_on_both_sides():
    with pytest.raises(wl.WireError, match=r"\(144, 176, 3\) uint8"):
        wl.Frame.from_image(1, 0, np.zeros((120, 160, 3), np.uint8), wl.FrameEncoding.RAW)
    header = struct.pack("<IQHHB", 1, 0, 176, 144, 0)
    with pytest.raises(wl.WireError, match="FRAME pixels: 10 bytes, expected 76032"):
        wl.decode(wl.HEADER.pack(wl.MAGIC, wl.VERSION, wl.Kind.FRAME, 0) + header + bytes(10))
    bad_png = wl.Frame(1, 0, wl.FrameEncoding.PNG, b"\x89PNG not really")
    with pytest.raises(wl.WireError, match="PNG does not decode"):
        roundtrip(bad_png).image()
    wrong_size = struct.pack("<IQHHB", 1, 0, 160, 120, 0)
    with pytest.raises(wl.WireError, match="size 160x120"):
        wl.decode(wl.HEADER.pack(wl.MAGIC, wl.VERSION, wl.Kind.FRAME, 0) + wrong_size)


def test_header_errors_say_what_is_wrong():
    good = wl.encode(wl.End(5))
    with pytest.raises(wl.WireError, match="shorter than its 8-byte header"):
        wl.decode(good[:5])
    with pytest.raises(wl.WireError, match="bad magic"):
        wl.decode(b"XX" + good[2:])
    with pytest.raises(wl.WireError, match=f"version 9, this build speaks {wl.VERSION}"):
        wl.decode(good[:2] + bytes([9]) + good[3:])
    with pytest.raises(wl.WireError, match="unknown kind 200"):
        wl.decode(good[:3] + bytes([200]) + good[4:])
    with pytest.raises(wl.WireError, match="END: 7 bytes, expected 8"):
        wl.decode(good[:-1])
    with pytest.raises(wl.WireError, match="BYE: 1 bytes, expected 0"):
        wl.decode(wl.encode(wl.Bye()) + b"\0")


def test_payload_values_are_checked():
    joints = bytearray(wl.encode(wl.Joints(0, tuple([512] * 18), (0, 0, 0), (0, 0, 0))))
    struct.pack_into("<H", joints, wl.HEADER.size + 8 + 2 * 4, 2000)  # servo 5
    with pytest.raises(wl.WireError, match="servo 5 position 2000 out of 0..1023"):
        wl.decode(bytes(joints))
    nan = wl.HEADER.pack(wl.MAGIC, wl.VERSION, wl.Kind.TORQUES, 0) + struct.pack("<Q18f", 0, *([float("nan")] * 18))
    with pytest.raises(wl.WireError, match="not finite"):
        wl.decode(nan)
    with pytest.raises(wl.WireError, match="robot name"):
        wl.decode(wl.HEADER.pack(wl.MAGIC, wl.VERSION, wl.Kind.HELLO, 0) + b"two words")
    with pytest.raises(wl.WireError, match="NEIGHBOURS: 8 bytes, expected 21"):
        wl.decode(wl.HEADER.pack(wl.MAGIC, wl.VERSION, wl.Kind.NEIGHBOURS, 0) + bytes([2]) + bytes(7))
    report = wl.encode(wl.Report(0, False, np.zeros((4, 4), np.uint8), None, {"a": 1}, {}))
    with pytest.raises(wl.WireError, match="REPORT: 1 trailing bytes"):
        wl.decode(report + b"\0")
    with pytest.raises(wl.WireError, match="REPORT cycles"):
        wl.decode(report[:-1])


def test_keys_and_names():
    assert wl.up_key("r1", "alpha") == "maslam/mission/r1/up/alpha"
    assert wl.down_key("r1", "alpha") == "maslam/mission/r1/down/alpha"
    assert wl.robot_token("r1", "alpha") == "maslam/mission/r1/robot/alpha"
    assert wl.world_token("r1") == "maslam/mission/r1/world"
    assert wl.name_from_key("maslam/mission/r1/up/beta") == "beta"
    assert wl.robot_bdaddr(0) == "00:02:EE:00:00:01" and wl.robot_bdaddr(15) == "00:02:EE:00:00:10"
    for bad in ("", "a/b", "a*", "x" * 65, "spa ce"):
        with pytest.raises(wl.WireError, match="robot name"):
            wl.up_key("r1", bad)
    with pytest.raises(wl.WireError, match="realm"):
        wl.world_token("a.b")


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_decode_or_raise_wire_error(data):
    try:
        seq, msg = wl.decode(data)
    except wl.WireError as exc:
        assert str(exc), "the error says what is wrong"
        return
    again = wl.encode(msg, seq)  # whatever is accepted is a well-formed message: it encodes and decodes alike
    assert wl.encode(wl.decode(again)[1], seq) == again


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(list(wl.Kind)), st.binary(max_size=400))
def test_random_payloads_behind_a_good_header_decode_or_raise_wire_error(kind, payload):
    data = wl.HEADER.pack(wl.MAGIC, wl.VERSION, int(kind), 1) + payload
    try:
        _seq, msg = wl.decode(data)
    except wl.WireError as exc:
        assert str(exc)
        return
    assert msg.KIND == kind
    if isinstance(msg, wl.Frame):
        try:
            image = msg.image()
        except wl.WireError:
            return
        assert image.ndim == 3 and image.shape[2] == 3


def test_welcome_carries_the_resampler_and_rejects_an_unknown_one():
    msg = wl.Welcome(1, 3, 16, 16, 250, (375, 3625, 16384), 2, 235_000, 100, resampler="systematic")
    assert roundtrip(msg).resampler == "systematic"
    data = bytearray(wl.encode(msg))
    at = wl.HEADER.size + wl.Welcome._S.size - 17  # the resampler byte sits before the two doubles
    assert data[at] == 1
    data[at] = 7
    with pytest.raises(wl.WireError, match="unknown resampler 7"):
        wl.decode(bytes(data))
    with pytest.raises(wl.WireError, match="resampler 'stratified'"):
        wl.encode(wl.Welcome(1, 3, 16, 16, 250, (0, 0, 0), 2, 235_000, 100, resampler="stratified"))


def test_welcome_carries_the_methods_features():
    msg = wl.Welcome(1, 3, 16, 16, 250, (375, 3625, 16384), 2, 235_000, 100, features=("border", "faces"))
    assert roundtrip(msg).features == ("border", "faces")
    assert roundtrip(wl.Welcome(1, 3, 16, 16, 250, (0, 0, 0), 2, 235_000, 100, features=())).features == ()
    assert roundtrip(wl.Welcome(1, 3, 16, 16, 250, (0, 0, 0), 2, 235_000, 100)).features is None
    with pytest.raises(wl.WireError, match="feature name"):
        wl.encode(wl.Welcome(1, 3, 16, 16, 250, (0, 0, 0), 2, 235_000, 100, features=("Faces!",)))
    data = wl.encode(msg)
    with pytest.raises(wl.WireError):
        wl.decode(data[:-1])  # the feature list cut short
