"""The project's motion set: well-formed, up to date with its generator, and carrying the gait signature."""

from __future__ import annotations

import json

import numpy as np
import pytest

from motions import default_motion_path
from motions.generate import render
from world.gait import GetupDetector, StepDetector, loops_back, reference_trajectory

KINDS = ("forward", "back", "turn_left", "turn_right", "side_left", "side_right", "crawl", "stand", "getup_front",
         "getup_back")


@pytest.fixture(scope="module")
def motion() -> dict:
    return json.loads(default_motion_path().read_text(encoding="utf-8"))


def stand_positions(motion: dict) -> list[int]:
    pages = {p["number"]: p for p in motion["pages"]}
    out = [512] * 19
    for sid, pos in pages[motion["commands"]["stand"]]["steps"][-1]["positions"].items():
        out[int(sid)] = pos
    return out


def detect(motion: dict, kind: str, count: int) -> tuple[list[str], int]:
    stand = stand_positions(motion)
    det = StepDetector()
    got = []
    traj = [stand] * 10 + list(reference_trajectory(motion, motion["commands"][kind], count, start=stand))
    for tick, joints in enumerate(traj):
        found = det.feed(tick * 8000, joints)
        if found:
            got.append(found)
    return got, len(traj)


def test_committed_json_is_what_the_generator_writes(motion: dict) -> None:
    assert default_motion_path().read_text(encoding="utf-8") == render()


def test_format_fields_and_ranges(motion: dict) -> None:
    assert motion["format"] == "maslam-motion" and motion["version"] == 1
    assert motion["joints"] == list(range(1, 19))
    assert set(motion["commands"]) == set(KINDS)
    numbers = [p["number"] for p in motion["pages"]]
    assert len(numbers) == len(set(numbers)) and all(1 <= n <= 255 for n in numbers)
    for p in motion["pages"]:
        assert p["next"] in (0, *numbers) and p["exit"] in (0, *numbers), p["name"]
        assert p["repeat"] >= 1 and p["speed_rate"] > 0 and p["accel"] >= 0
        assert set(p["compliance"]) == {str(i) for i in range(1, 19)}
        assert all(1 <= v <= 7 for v in p["compliance"].values())
        assert 1 <= len(p["steps"]) <= 7
        for s in p["steps"]:
            assert set(s["positions"]) == {str(i) for i in range(1, 19)}
            assert all(0 <= v <= 1023 for v in s["positions"].values())
            assert 1 <= s["time"] <= 255 and 0 <= s["pause"] <= 255
    assert all(motion["commands"][k] in numbers for k in KINDS)


def page_ticks(page: dict) -> int:
    return sum(s["time"] + s["pause"] for s in page["steps"])


def test_walking_families_have_start_two_middles_and_end(motion: dict) -> None:
    pages = {p["number"]: p for p in motion["pages"]}
    for kind in ("forward", "back", "turn_left", "turn_right", "side_left", "side_right", "crawl"):
        start = pages[motion["commands"][kind]]
        mid1 = pages[start["next"]]
        mid2 = pages[mid1["next"]]
        assert mid2["next"] == mid1["number"], kind
        assert not loops_back(pages, start["number"])
        assert loops_back(pages, mid1["number"]) and loops_back(pages, mid2["number"])
        end = pages[mid1["exit"]]
        assert mid2["exit"] == end["number"] == start["exit"]
        assert end["next"] == 0
        assert mid1["name"].endswith("_M_L") or mid1["name"].endswith("_M_R")
        if kind == "crawl":
            assert page_ticks(mid1) == page_ticks(mid2) == 200   # 1.6 s, four times a walking step
        else:
            assert page_ticks(mid1) == page_ticks(mid2) == 50    # 0.40 s, like the type-A set at rate 2.7


@pytest.mark.parametrize("kind", ["forward", "back", "turn_left", "turn_right", "side_left", "side_right", "crawl"])
@pytest.mark.parametrize("count", [1, 2, 5])
def test_each_middle_page_is_exactly_one_detected_step(motion: dict, kind: str, count: int) -> None:
    got, _ = detect(motion, kind, count)
    assert got == [kind] * count


@pytest.mark.parametrize("kind", ["stand", "getup_front", "getup_back"])
def test_non_walking_pages_take_no_steps(motion: dict, kind: str) -> None:
    got, _ = detect(motion, kind, 1)
    assert got == []


@pytest.mark.parametrize(("kind", "face_down"), [("getup_front", True), ("getup_back", False)])
def test_getup_pages_carry_the_getup_signature_for_their_side_only(motion: dict, kind: str, face_down: bool) -> None:
    stand = stand_positions(motion)
    right, wrong = GetupDetector(face_down), GetupDetector(not face_down)
    hits_right = hits_wrong = 0
    for tick, joints in enumerate(reference_trajectory(motion, motion["commands"][kind], 1, start=stand)):
        hits_right += right.feed(tick * 8000, joints)
        hits_wrong += wrong.feed(tick * 8000, joints)
    assert (hits_right, hits_wrong) == (1, 0)


@pytest.mark.parametrize("seed", range(4))
def test_random_and_frozen_input_is_never_a_step(seed: int) -> None:
    rng = np.random.default_rng(seed)
    det = StepDetector()
    t = 0
    for _ in range(5000):  # uniform noise: every tick a new random posture
        t += 8000
        assert det.feed(t, [int(v) for v in rng.integers(0, 1024, 19)]) is None
    frozen = [int(v) for v in rng.integers(0, 1024, 19)]
    for _ in range(2000):
        t += 8000
        assert det.feed(t, frozen) is None
    # random key frames reached at servo speed: smooth but meaningless motion
    cur = np.full(19, 512.0)
    for _ in range(150):
        goal = rng.integers(100, 924, 19).astype(float)
        for _ in range(int(rng.integers(5, 60))):
            cur += np.clip(goal - cur, -9, 9)
            t += 8000
            assert det.feed(t, [int(v) for v in cur]) is None


def test_lean_without_lift_is_no_step_and_is_counted(motion: dict) -> None:
    stand = stand_positions(motion)
    det = StepDetector()
    t = 0
    traj = [stand] * 10
    for lean in list(range(0, 60, 6)) + [60] * 30 + list(range(60, -1, -6)):
        j = list(stand)
        j[17] = 512 + lean // 2
        j[18] = 512 - lean // 2
        traj.append(j)
    for joints in traj:
        t += 8000
        assert det.feed(t, joints) is None
    assert det.counters.no_foot_lift == 1
