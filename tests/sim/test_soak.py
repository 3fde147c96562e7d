"""The soak's watcher (`python -m benchmarks.soak`): it must see what it is for — a counter that falls, a buffer
that keeps growing — and a short real mission must show neither."""

from __future__ import annotations

import tracemalloc

import pytest

from benchmarks.soak import Columns, Sample, Watcher, findings, heap_view, walk
from sim.mission import Mission, MissionConfig
from world.arena import load_arena


def _samples(sizes: list[dict[str, int]], counters: list[dict[str, int]]) -> list[Sample]:
    return [Sample(minute=i + 1.0, rss_mib=100.0 + i, sizes=s, counters=c)
            for i, (s, c) in enumerate(zip(sizes, counters, strict=True))]


def test_findings_flag_a_falling_counter_a_huge_one_and_a_growing_buffer_but_not_a_bounded_one():
    sizes = [{"R.queue": 10 * i, "R.cache": min(40, 10 * i), "R.embodiment.pose_errors": 60 * i} for i in range(8)]
    counters = [{"R.counters.sent": 5 * i, "R.counters.seq": 7 - i if i > 4 else i, "R.counters.big": i << 31}
                for i in range(8)]
    out = findings(_samples(sizes, counters))
    assert [g["path"] for g in out["containers_growing"]] == ["R.queue"]
    assert [g["path"] for g in out["records_growing_by_design"]] == ["R.embodiment.pose_errors"]
    assert out["counters_that_fell"] == ["R.counters.seq"]
    assert out["counters_over_int32"] == ["R.counters.big"]
    assert out["rss_mib_at_5"] == 104.0 and out["rss_growth_5_to_end_mib"] == 3.0


def test_walk_finds_counters_and_buffers_by_path():
    class Counters:
        def __init__(self) -> None:
            self.sent = 3

    class Node:
        def __init__(self) -> None:
            self.counters = Counters()
            self.inbox = [b"a", b"b"]
            self.mission = object()  # a back-reference: not followed

    sizes, counters = walk(Node(), "N")
    assert counters == {"N.counters.sent": 3}
    assert sizes["N.inbox"] == 2 and not any(p.startswith("N.mission") for p in sizes)


def test_a_stored_sample_costs_eight_bytes_a_path_and_reads_back_as_it_was():
    columns = Columns()
    first = columns.row({f"Robot{i % 8}.phone.team.counters.field{i}": 1000 + i for i in range(3000)})
    again = {f"Robot{i % 8}.phone.team.counters.field{i}": 5000 + i for i in range(3001)}  # fresh strings, one more
    tracemalloc.start()
    try:
        second = columns.row(again)
        kept, _peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert kept < 3001 * 8 + 2048  # the numbers only: the path strings are the first sample's
    assert dict(first) == {p: v - 4000 for p, v in again.items() if not p.endswith("field3000")}
    assert dict(second) == again and len(first) == 3000 and "Robot0.phone.team.counters.field3000" not in first
    assert next(iter(second)) is next(iter(first))


def test_heap_view_tells_python_objects_from_c_buffers_and_sees_them_go():
    import gc

    gc.collect()  # the suite's garbage, freed by a collection in the middle, would hide the 10 MiB made here
    gc.disable()
    try:
        before = heap_view()
        if "c_in_use_mib" not in before:
            pytest.skip("not glibc: no mallinfo2")
        small = [(float(i), float(i)) for i in range(100_000)]  # ~10 MiB of tuples and floats: Python's arenas
        mid = heap_view()
        big = [bytearray(64 << 10) for _ in range(64)]  # 4 MiB in 64 KiB buffers: the C heap (under mmap's limit)
        top = heap_view()
        del small, big
        after = heap_view()
    finally:
        gc.enable()
    assert mid["py_in_use_mib"] - before["py_in_use_mib"] > 8 and mid["py_blocks"] - before["py_blocks"] > 250_000
    assert top["c_in_use_mib"] + top["c_mmap_mib"] - mid["c_in_use_mib"] - mid["c_mmap_mib"] > 3.9
    assert after["py_in_use_mib"] < mid["py_in_use_mib"] - 8
    assert after["c_in_use_mib"] + after["c_mmap_mib"] < top["c_in_use_mib"] + top["c_mmap_mib"] - 3.9
    assert top["anon_mib"] > 0 and top["file_mib"] > 0 and top["threads"] >= 1


def test_a_short_two_robot_mission_keeps_its_counters_rising_and_its_state_bounded():
    watcher = Watcher(every_s=5)
    mission = Mission(MissionConfig(arena=load_arena("arena1"), agents=2, minutes=0.5, seed=1, recorder=watcher))
    try:
        mission.run()
    finally:
        mission.close()
    assert len(watcher.samples) == 6
    assert all(s.heap["py_in_use_mib"] > 0 and s.heap["threads"] > 1 for s in watcher.samples)
    out = findings(watcher.samples)
    assert out["counters_watched"] > 100 and out["containers_watched"] > 100
    assert out["counters_that_fell"] == [] and out["counters_over_int32"] == []
    assert out["largest_counter"][1] > 0
