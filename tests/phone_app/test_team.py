"""Team message codec, merge rule and team node (acks, deltas, snapshots, joins and leaves)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from phone_app import team
from phone_app.team import Ack, TeamMessage, TeamMessageError, TeamNode, decode, encode, merge_landmarks

# -- codec --------------------------------------------------------------------------------------------------

poses = st.tuples(st.integers(-32768, 32767), st.integers(-32768, 32767), st.integers(0, 65535))


@st.composite
def messages(draw):
    rows = draw(st.integers(1, 64))
    cols = draw(st.integers(1, 64))
    ncells = rows * cols
    cells = sorted(draw(st.sets(st.integers(0, ncells - 1), max_size=min(ncells, 200))))
    values = draw(st.lists(st.integers(0, 255), min_size=len(cells), max_size=len(cells)))
    gates = draw(st.lists(st.booleans(), min_size=len(cells), max_size=len(cells)))
    acks = draw(st.lists(st.builds(Ack, st.integers(0, 254), st.integers(0, 65535), st.integers(0, 65535)),
                         max_size=team.MAX_ACKS))
    return TeamMessage(
        sender=draw(st.integers(0, 254)), seq=draw(st.integers(0, 65535)), rows=rows, cols=cols,
        pose=draw(poses), target=draw(st.none() | poses), acks=tuple(acks), cells=tuple(cells),
        values=tuple(values), snapshot=draw(st.booleans()), gates=tuple(gates) if any(gates) else (),
        spread_mm=draw(st.none() | st.integers(0, team.SPREAD_MAX).map(lambda u: u * team.SPREAD_UNIT_MM)),
    )


@settings(max_examples=300, deadline=None)
@given(messages())
def test_codec_round_trip(msg):
    data = encode(msg, mtu=100_000)
    assert len(data) == team.encoded_size(msg)
    assert decode(data, rows=msg.rows, cols=msg.cols) == msg


@settings(max_examples=300, deadline=None)
@given(messages(), st.data())
def test_corrupted_messages_only_raise_team_errors(msg, data):
    raw = bytearray(encode(msg, mtu=100_000))
    how = data.draw(st.sampled_from(["flip", "truncate", "extend"]))
    if how == "flip":
        pos = data.draw(st.integers(0, len(raw) - 1))
        raw[pos] ^= 1 << data.draw(st.integers(0, 7))
    elif how == "truncate":
        raw = raw[: data.draw(st.integers(0, len(raw) - 1))]
    else:
        raw += bytes(data.draw(st.binary(min_size=1, max_size=8)))
    with pytest.raises(TeamMessageError):
        decode(bytes(raw))


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=700))
def test_random_bytes_never_crash_the_decoder(raw):
    try:
        msg = decode(raw)
    except TeamMessageError as exc:
        assert exc.reason in {f for f in team.TeamCounters.__dataclass_fields__}
    else:  # astronomically unlikely, but then it must be a valid message
        assert msg.sender != team.NO_ID


def _with_crc(body: bytes) -> bytes:
    from bridge import crc
    return body + crc.x25(body).to_bytes(2, "little")


def test_valid_crc_but_out_of_range_fields_are_rejected_with_reason():
    small = encode(TeamMessage(1, 7, 8, 8, (100, 200, 0), cells=(3, 10), values=(128, 1)))
    body = bytearray(small[:-2])
    # cell index beyond the 64-cell map: GAPS block is two 1-byte gaps then two values; patch the second gap
    body[len(body) - 3] = 0x7F
    with pytest.raises(TeamMessageError) as err:
        decode(_with_crc(bytes(body)))
    good = encode(TeamMessage(1, 7, 16, 16, (100, 200, 0), cells=(3, 10), values=(128, 1)))
    assert err.value.reason == "bad_field" and "outside" in str(err.value)
    with pytest.raises(TeamMessageError) as err:
        decode(good, rows=64, cols=64)
    assert err.value.reason == "geometry_mismatch"
    far = encode(TeamMessage(1, 7, 16, 16, (30000, 200, 0)))
    with pytest.raises(TeamMessageError) as err:
        decode(far, bounds_mm=(0, 0, 4000, 4000))
    assert err.value.reason == "bad_field" and "pose" in str(err.value)
    with pytest.raises(TeamMessageError) as err:
        decode(b"X" + good[1:])
    assert err.value.reason == "bad_magic"


def test_encode_rejects_bad_fields_and_oversize():
    with pytest.raises(ValueError, match="sender"):
        encode(TeamMessage(255, 0, 16, 16, (0, 0, 0)))
    with pytest.raises(ValueError, match="strictly increasing"):
        encode(TeamMessage(1, 0, 16, 16, (0, 0, 0), cells=(5, 5), values=(1, 1)))
    with pytest.raises(ValueError, match="int16"):
        encode(TeamMessage(1, 0, 16, 16, (40000, 0, 0)))
    full = TeamMessage(1, 0, 64, 64, (0, 0, 0), cells=tuple(range(4096)), values=(200,) * 4096)
    with pytest.raises(ValueError, match="MTU"):
        encode(full, mtu=672)


def test_size_bounds_16x16_worst_case_fits_one_sdu():
    worst = TeamMessage(1, 0, 16, 16, (0, 0, 0), (1, 1, 1), tuple(Ack(i, 0, 0) for i in range(4)),
                        tuple(range(256)), (255,) * 256)
    data = encode(worst, mtu=team.DEFAULT_MTU)
    assert len(data) <= 672
    assert len(data) == team.header_size(4, True) + 2 + 1 + 1 + 32 + 256  # BITMAP block
    sparse = TeamMessage(1, 0, 16, 16, (0, 0, 0), cells=(0, 40, 160), values=(128, 129, 130))
    assert len(encode(sparse)) == team.header_size(0, False) + 2 + 3 + 3  # GAPS: 1-byte gaps


def test_gaps_chosen_for_sparse_bitmap_for_dense():
    sparse = np.array([0, 1000, 4000])
    dense = np.arange(0, 600, 2)
    g, b = team.block_sizes(sparse)
    assert g < b
    g, b = team.block_sizes(dense)
    assert b < g


# -- merge --------------------------------------------------------------------------------------------------

def test_merge_rule_keeps_larger_recency_takes_new_ignores_zero():
    grid = np.zeros((4, 4), dtype=np.uint8)
    grid[0, 0] = 200  # existing, larger than received -> kept
    grid[0, 1] = 50  # existing, smaller than received -> raised
    changed = merge_landmarks(grid, [0, 1, 2, 3], [100, 90, 128, 0])
    assert grid[0, 0] == 200 and grid[0, 1] == 90 and grid[0, 2] == 128 and grid[0, 3] == 0
    assert changed == 2
    grid[1, 1] = 77
    merge_landmarks(grid, [5], [0])  # the sender lost it; we keep ours
    assert grid[1, 1] == 77


def test_merge_rejects_indices_outside_grid():
    with pytest.raises(ValueError, match="outside"):
        merge_landmarks(np.zeros((2, 2), np.uint8), [4], [1])


# -- node ---------------------------------------------------------------------------------------------------

def _random_map(rng, rows, cols, n):
    grid = np.zeros((rows, cols), dtype=np.uint8)
    idx = rng.choice(rows * cols, size=n, replace=False)
    grid.reshape(-1)[idx] = rng.integers(1, 256, size=n)
    return grid


def test_two_nodes_converge_to_cellwise_max_and_deltas_shrink():
    rng = np.random.default_rng(1)
    a, b = TeamNode(1, 16, 16), TeamNode(2, 16, 16)
    ga, gb = _random_map(rng, 16, 16, 30), _random_map(rng, 16, 16, 25)
    expected = np.maximum(ga, gb)
    sizes = []
    for t in range(6):
        da = a.make_message(ga, (500, 500, 0), (1000, 1000, 0), now_us=t)
        b.receive(da, t, gb)
        db = b.make_message(gb, (900, 900, 0), None, now_us=t)
        a.receive(db, t, ga)
        sizes.append(len(da))
    assert np.array_equal(ga, expected) and np.array_equal(gb, expected)
    # once acked and echoed, nothing but header + acks is sent
    assert sizes[-1] == team.header_size(1, True)
    assert b.teammates[1].pose == (500, 500, 0) and b.teammates[1].target == (1000, 1000, 0)
    assert a.teammates[2].target is None


def test_lost_message_is_resent_after_ack_shows_the_hole():
    a, b = TeamNode(1, 16, 16, snapshot_every=0), TeamNode(2, 16, 16, snapshot_every=0)
    ga, gb = np.zeros((16, 16), np.uint8), np.zeros((16, 16), np.uint8)
    b.receive(a.make_message(ga, (0, 0, 0)), 0, gb)  # a knows nothing of b yet
    a.receive(b.make_message(gb, (0, 0, 0)), 0, ga)
    ga[3, 4] = 128
    lost = a.make_message(ga, (0, 0, 0))  # dropped by the radio
    assert decode(lost).cells == (3 * 16 + 4,)
    ga[5, 5] = 140
    b.receive(a.make_message(ga, (0, 0, 0)), 1, gb)  # carries only the newer change (first one in flight)
    assert gb[3, 4] == 0 and gb[5, 5] == 140
    a.receive(b.make_message(gb, (0, 0, 0)), 2, ga)  # ack: highest = 2, bit for seq 1 clear
    again = decode(a.make_message(ga, (0, 0, 0)))
    assert again.cells == (3 * 16 + 4,)
    b.receive(team.encode(again), 3, gb)
    assert gb[3, 4] == 128


def test_64x64_full_map_split_within_mtu_and_all_landmarks_arrive():
    rng = np.random.default_rng(2)
    a, b = TeamNode(1, 64, 64, mtu=300), TeamNode(2, 64, 64, mtu=300)
    ga = _random_map(rng, 64, 64, 900)
    gb = np.zeros((64, 64), np.uint8)
    for t in range(40):
        data = a.make_message(ga, (0, 0, 0), now_us=t)
        assert len(data) <= 300
        b.receive(data, t, gb)
        a.receive(b.make_message(gb, (0, 0, 0), now_us=t), t, ga)
        if np.array_equal(gb, ga):
            break
    assert np.array_equal(gb, ga)
    assert a.max_message_bytes <= 300


def test_late_joiner_gets_existing_landmarks_and_silent_robot_expires():
    rng = np.random.default_rng(3)
    a = TeamNode(1, 16, 16, expiry_us=5_000_000)
    ga = _random_map(rng, 16, 16, 20)
    for t in range(3):  # nobody listening yet; a keeps talking, nobody waits
        a.make_message(ga, (0, 0, 0), now_us=t * 1_000_000)
    c = TeamNode(3, 16, 16)
    gc = np.zeros((16, 16), np.uint8)
    c.receive(c.make_message(gc, (0, 0, 0)), 0, gc)  # own echo is rejected and counted
    assert c.counters.own_id == 1
    a.receive(c.make_message(gc, (10, 10, 0)), 3_000_000, ga)
    c.receive(a.make_message(ga, (0, 0, 0), now_us=3_000_000), 3_000_000, gc)
    assert np.array_equal(gc, ga)
    assert set(a.teammates) == {3}
    a.make_message(ga, (0, 0, 0), now_us=9_000_000)  # c silent for 6 s > expiry
    assert a.teammates == {} and a.counters.expired == 1


def test_nearest_teammate_and_duplicate_counting():
    me = TeamNode(1, 16, 16)
    g = np.zeros((16, 16), np.uint8)
    far, near = TeamNode(2, 16, 16), TeamNode(3, 16, 16)
    me.receive(far.make_message(g, (3000, 3000, 0)), 0)
    data = near.make_message(g, (600, 500, 0), (2000, 100, 0))
    me.receive(data, 0)
    me.receive(data, 1)
    assert me.counters.duplicate == 1
    mate = me.nearest(500, 500)
    assert mate.robot_id == 3 and mate.target == (2000, 100, 0)


def test_node_counts_rejects_and_never_raises():
    me = TeamNode(1, 16, 16)
    assert me.receive(b"\x00" * 3, 0) is None
    assert me.receive(b"T\x09" + b"\x00" * 30, 0) is None
    other = TeamNode(2, 8, 8)
    assert me.receive(other.make_message(np.zeros((8, 8), np.uint8), (0, 0, 0)), 0) is None
    assert me.counters.truncated == 1 and me.counters.bad_version == 1 and me.counters.geometry_mismatch == 1
    assert me.counters.rejected == 3 and me.teammates == {}


def test_mtu_below_minimum_refused():
    with pytest.raises(ValueError, match="MTU"):
        TeamNode(1, 16, 16, mtu=20)


def _pair(**kw):
    a, b = TeamNode(1, 16, 16, **kw), TeamNode(2, 16, 16, **kw)
    ga, gb = np.zeros((16, 16), np.uint8), np.zeros((16, 16), np.uint8)
    return a, b, ga, gb


def _exchange(a, b, ga, gb, t):
    b.receive(a.make_message(ga, (0, 0, 0), now_us=t), t, gb)
    a.receive(b.make_message(gb, (0, 0, 0), now_us=t), t, ga)


def test_paper_rule_keeps_a_landmark_the_sender_dropped_retraction_option_follows_it():
    for follow, expected in ((False, 128), (True, 0)):
        a, b, ga, gb = _pair(follow_retractions=follow)
        ga[2, 2] = 128
        gb[5, 5] = 90
        _exchange(a, b, ga, gb, 0)
        assert gb[2, 2] == 128
        ga[2, 2] = 0  # a's camera swept it away
        _exchange(a, b, ga, gb, 1)
        assert gb[2, 2] == expected
        assert gb[5, 5] == 90  # b's own landmark is never touched by someone else's zero
        assert b.counters.retracted == (1 if follow else 0)
        if follow:  # and b does not echo it back to a
            _exchange(a, b, ga, gb, 2)
            assert ga[2, 2] == 0


def test_retraction_ignored_when_our_camera_confirmed_the_landmark():
    a, b, ga, gb = _pair(follow_retractions=True)
    ga[2, 2] = 128
    _exchange(a, b, ga, gb, 0)
    gb[2, 2] += 1  # b saw it too
    ga[2, 2] = 0
    _exchange(a, b, ga, gb, 1)
    assert gb[2, 2] == 129


def test_restarted_peer_gets_everything_again():
    a = TeamNode(1, 16, 16, snapshot_every=0)
    ga = np.zeros((16, 16), np.uint8)
    ga[1, 1] = ga[7, 7] = 128
    b = TeamNode(2, 16, 16)
    gb = np.zeros((16, 16), np.uint8)
    for t in range(40):
        _exchange(a, b, ga, gb, t)
    assert decode(a.make_message(ga, (0, 0, 0))).cells == ()  # b has everything
    rebooted = TeamNode(2, 16, 16)  # b rebooted: empty map, seq from 0 again (far behind 39)
    a.receive(rebooted.make_message(np.zeros((16, 16), np.uint8), (0, 0, 0)), 50, ga)
    assert a.counters.restarts == 1
    assert set(decode(a.make_message(ga, (0, 0, 0))).cells) == {1 * 16 + 1, 7 * 16 + 7}


def test_per_message_mtu_override_is_respected():
    rng = np.random.default_rng(9)
    node = TeamNode(1, 64, 64)
    grid = _random_map(rng, 64, 64, 400)
    kind = np.where(rng.random((64, 64)) < 0.5, team.GATE, team.WALL).astype(np.uint8)
    for mtu in (48, 100, 672):
        assert len(node.make_message(grid, (0, 0, 0), (0, 0, 0), mtu=mtu)) <= mtu
        data = TeamNode(1, 64, 64).make_message(grid, (0, 0, 0), (0, 0, 0), mtu=mtu, kind=kind)
        assert len(data) <= mtu and (mtu < 100 or any(decode(data).gates))
    with pytest.raises(ValueError, match="MTU"):
        node.make_message(grid, (0, 0, 0), mtu=47)


def test_gate_classes_travel_with_landmarks():
    a, b, ga, gb = _pair()
    ka, kb = np.zeros((16, 16), np.uint8), np.zeros((16, 16), np.uint8)
    ga[2, 2], ka[2, 2] = 128, team.GATE
    ga[3, 3], ka[3, 3] = 140, team.WALL
    gb[2, 2] = 200  # b has it stronger but never classified it
    data = a.make_message(ga, (0, 0, 0), kind=ka)
    msg = decode(data)
    assert msg.gates == (True, False)
    assert len(data) == team.encoded_size(msg)
    b.receive(data, 0, gb, kind=kb)
    assert kb[2, 2] == team.GATE and kb[3, 3] == team.WALL and gb[2, 2] == 200
    plain = a.make_message(ga, (0, 0, 0))  # no kind given: no gate bits, receiver takes walls
    assert not decode(plain).gates


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_lossy_reordering_links_still_converge_to_the_cellwise_max(data):
    """Loss, duplication and reordering on every link, maps growing meanwhile; after a few clean rounds every
    robot holds the cell-wise max of all maps (the paper's merge), and no SDU ever exceeded the MTU."""
    n_nodes = data.draw(st.integers(2, 3))
    mtu = data.draw(st.sampled_from([48, 80, 672]))
    snapshot_every = data.draw(st.sampled_from([0, 5]))
    nodes = [TeamNode(i + 1, 8, 8, mtu=mtu, snapshot_every=snapshot_every) for i in range(n_nodes)]
    grids = [np.zeros((8, 8), np.uint8) for _ in nodes]
    truth = [np.zeros((8, 8), np.uint8) for _ in nodes]  # what each robot's own camera put in
    delayed: list[tuple[int, bytes]] = []
    t = 0
    for _ in range(data.draw(st.integers(1, 40))):
        t += 100_000
        i = data.draw(st.integers(0, n_nodes - 1))
        for _ in range(data.draw(st.integers(0, 3))):  # own observations only ever raise a cell here
            cell = data.draw(st.integers(0, 63))
            value = data.draw(st.integers(1, 255))
            r, c = divmod(cell, 8)
            truth[i][r, c] = max(truth[i][r, c], value)
            grids[i][r, c] = max(grids[i][r, c], value)
        sdu = nodes[i].make_message(grids[i], (0, 0, 0), None, now_us=t)
        assert len(sdu) <= mtu
        for j in range(n_nodes):
            if j == i:
                continue
            fate = data.draw(st.sampled_from(["deliver", "lose", "duplicate", "delay"]))
            if fate in ("deliver", "duplicate"):
                nodes[j].receive(sdu, t, grids[j])
            if fate == "duplicate":
                nodes[j].receive(sdu, t, grids[j])
            if fate == "delay":
                delayed.append((j, sdu))
        if delayed and data.draw(st.booleans()):
            j, old = delayed.pop(0)
            nodes[j].receive(old, t, grids[j])
    expected = np.maximum.reduce(truth)
    for _ in range(40):  # clean rounds, everybody talks in turn
        t += 100_000
        for i in range(n_nodes):
            sdu = nodes[i].make_message(grids[i], (0, 0, 0), None, now_us=t)
            assert len(sdu) <= mtu
            for j in range(n_nodes):
                if j != i:
                    nodes[j].receive(sdu, t, grids[j])
        if all(np.array_equal(g, expected) for g in grids):
            break
    for g in grids:
        assert np.array_equal(g, expected)


def test_live_teammates_expires_silent_robots_without_sending():
    me = TeamNode(1, 16, 16, expiry_us=2_000_000)
    g = np.zeros((16, 16), np.uint8)
    me.receive(TeamNode(2, 16, 16).make_message(g, (100, 100, 0)), 0)
    me.receive(TeamNode(3, 16, 16).make_message(g, (200, 100, 0)), 1_500_000)
    assert [m.robot_id for m in me.live_teammates(1_900_000)] == [2, 3]
    assert [m.robot_id for m in me.live_teammates(3_000_000)] == [3]


def test_retraction_applies_when_our_camera_only_wore_the_landmark_down():
    a, b, ga, gb = _pair(follow_retractions=True)
    ga[2, 2] = 128
    _exchange(a, b, ga, gb, 0)
    gb[2, 2] -= 3  # b's empty rays crossed it: evidence against
    ga[2, 2] = 0
    _exchange(a, b, ga, gb, 1)
    assert gb[2, 2] == 0


def test_share_min_recency_keeps_unconfirmed_landmarks_home():
    a, b, ga, gb = _pair(share_min_recency=130)
    ga[1, 1] = 128  # seen once
    ga[2, 2] = 140  # confirmed
    _exchange(a, b, ga, gb, 0)
    assert gb[1, 1] == 0 and gb[2, 2] == 140
    ga[1, 1] = 131  # now confirmed: it goes out
    _exchange(a, b, ga, gb, 1)
    assert gb[1, 1] == 131


def test_absolute_worst_case_16x16_message_fits_the_default_mtu():
    worst = TeamMessage(254, 65535, 16, 16, (32767, -32768, 65535), (1, 2, 3),
                        tuple(Ack(i, 65535, 65535) for i in range(team.MAX_ACKS)), tuple(range(256)), (255,) * 256,
                        True, (True,) * 256)
    data = encode(worst, mtu=team.DEFAULT_MTU)
    assert len(data) == 423 and decode(data) == worst


# -- seen rows (beyond the paper, off by default) ----------------------------------------------------------------

def test_seen_rows_round_trip_and_malformed_blocks_are_rejected():
    bits = tuple(bool((i * 7) % 3 == 0) for i in range(3 * 16))
    msg = TeamMessage(sender=1, seq=9, rows=16, cols=16, pose=(100, 200, 300), seen_first_row=5, seen_rows=bits)
    data = encode(msg)
    assert decode(data, rows=16, cols=16) == msg
    assert len(data) == len(encode(TeamMessage(1, 9, 16, 16, (100, 200, 300)))) + 2 + 6
    with pytest.raises(ValueError, match="seen rows"):
        encode(TeamMessage(1, 9, 16, 16, (0, 0, 0), seen_first_row=14, seen_rows=bits))  # rows 14..16: off the map
    body = bytearray(data[:-2])
    at = len(body) - 6 - 2
    body[at + 1] = 12  # 12 rows from row 5 leave a 16-row map
    with pytest.raises(TeamMessageError, match="outside the 16-row map"):
        decode(bytes(body) + team._U16.pack(team.crc.x25(bytes(body))), rows=16, cols=16)


def test_seen_rows_travel_in_turn_and_are_ored_into_the_receivers_mask():
    grid = np.zeros((16, 16), np.uint8)
    seen = np.zeros((16, 16), np.uint8)
    seen[2, 3] = seen[9, 9] = seen[15, 0] = 1
    a = TeamNode(0, 16, 16, seen_bytes=8)  # 4 rows of 16 cells per message
    b = TeamNode(1, 16, 16)
    theirs = np.zeros((16, 16), np.uint8)
    theirs[0, 0] = 1
    for k in range(4):
        msg = b.receive(a.make_message(grid, (0, 0, 0), seen=seen), now_us=k, seen=theirs)
        assert msg.seen_first_row == 4 * k and len(msg.seen_rows) == 64
    assert theirs[2, 3] and theirs[9, 9] and theirs[15, 0] and theirs[0, 0]  # ORed, nothing lost
    assert int(theirs.sum()) == 4
    plain = TeamNode(2, 16, 16)  # seen_bytes 0: the paper's message, no block
    assert b.receive(plain.make_message(grid, (0, 0, 0), seen=seen), now_us=9, seen=theirs).seen_rows == ()


# -- the sender's spread (beyond the paper: `teammate-sightings`, off by default) ---------------------------------

def test_spread_round_trips_as_one_byte_and_a_message_without_it_is_version_2_unchanged():
    plain = TeamMessage(1, 9, 16, 16, (100, 200, 300), target=(5, 6, 7), acks=(Ack(2, 3, 4),))
    sure = TeamMessage(1, 9, 16, 16, (100, 200, 300), target=(5, 6, 7), acks=(Ack(2, 3, 4),), spread_mm=56)
    a, b = encode(plain), encode(sure)
    assert a[1] == 2 and b[1] == 3  # the version-2 decoder still reads every message that carries no spread
    assert len(b) == len(a) + 1 == team.header_size(1, True, True)
    assert len(b) == team.encoded_size(sure) and len(a) == team.encoded_size(plain)
    assert decode(a) == plain and decode(a).spread_mm is None
    assert decode(b) == sure and decode(b).spread_mm == 56
    # rounded up (never read as surer than it is) and capped at 2 m
    assert [team.spread_byte(v) for v in (0, 1, 8, 9, 2000, 99_999)] == [0, 1, 1, 2, 250, 250]
    with pytest.raises(ValueError, match="multiple of 8"):
        encode(TeamMessage(1, 9, 16, 16, (0, 0, 0), spread_mm=57))


def test_a_bad_spread_byte_and_a_spread_flag_in_version_2_are_rejected():
    data = bytearray(encode(TeamMessage(1, 9, 16, 16, (100, 200, 300), spread_mm=80)))
    at = 8 + 6  # head, pose: the spread byte
    assert data[at] == 10
    body = bytearray(data[:-2])
    body[at] = team.SPREAD_MAX + 1
    with pytest.raises(TeamMessageError) as err:
        decode(_with_crc(bytes(body)))
    assert err.value.reason == "bad_field" and "spread byte 251" in str(err.value) and err.value.offset == at
    body = bytearray(data[:-2])
    body[1] = 2  # a version-2 message has no spread flag
    with pytest.raises(TeamMessageError, match="unknown flag bits 0x10 in version 2"):
        decode(_with_crc(bytes(body)))
    body[1] = 4
    with pytest.raises(TeamMessageError) as err:
        decode(_with_crc(bytes(body)))
    assert err.value.reason == "bad_version"


def test_spread_reaches_the_teammates_table_and_the_message_still_fits_the_mtu():
    grid = np.full((16, 16), 200, np.uint8)  # every cell a landmark: the biggest message there is
    a, b = TeamNode(0, 16, 16), TeamNode(1, 16, 16)
    for peer in range(2, 2 + team.MAX_ACKS):  # 15 acks in the header
        a.receive(TeamNode(peer, 16, 16).make_message(np.zeros((16, 16), np.uint8), (0, 0, 0)), now_us=0)
    for mtu in range(team.MIN_MTU, team.MIN_MTU + 12):  # the byte counted where the acks and landmarks are fitted
        data = a.make_message(grid, (500, 600, 0), target=(1, 2, 3), now_us=1, mtu=mtu, spread_mm=61)
        msg = decode(data)
        assert len(data) <= mtu and len(msg.acks) == (mtu - team.header_size(0, True, True)) // 5
    msg = b.receive(data, now_us=2)
    assert msg.spread_mm == 64 and b.teammates[0].spread_mm == 64
    assert b.receive(a.make_message(grid, (500, 600, 0), now_us=3), now_us=4).spread_mm is None
    assert b.teammates[0].spread_mm is None  # it stopped sending one: no stale confidence kept
