"""`maslam conformance` against `maslam controller --pty`: a faithful emulator passes every check, a deliberately
faulty one (BusFaults options) fails exactly the checks that describe its fault. Real pty, official dynamixel_sdk.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import helpers
from bridge.controller_client import sdk_port
from helpers import REPO
from host import conformance as cf
from tools.cli import main

LATENCY = "25"  # ms: the emulator shares a small CI box with the SDK's busy-polling client; replies can lag
READ_ONLY = {c.name for c in cf.CHECKS if not c.writes}
ALL = {c.name for c in cf.CHECKS}


def emulator(tmp_path: Path, *extra: str):
    return helpers.emulator(*extra, runtime_dir=tmp_path / "rt")


def settings(path: str, ids: list[int]) -> dict[int, bytes]:
    """EEPROM and the RAM registers the write checks touch, to prove they were restored."""
    port = sdk_port(path, latency_ms=float(LATENCY))
    try:
        from dynamixel_sdk import PacketHandler

        ph = PacketHandler(1.0)
        out = {}
        for sid in ids:
            data, result, _ = ph.readTxRx(port, sid, 0, 48)
            assert result == 0
            out[sid] = bytes(data[:19]) + bytes(data[24:34]) + bytes(data[44:45])  # skip present values
        return out
    finally:
        port.closePort()


def conformance(path: str, report: Path, *extra: str) -> tuple[int, dict]:
    code = main(["conformance", "--port", path, "--no-progress", "--latency-ms", LATENCY, "--retries", "3",
                 "--json", str(report), *extra])
    return code, json.loads(report.read_text())


def outcome(rep: dict) -> tuple[set[str], set[str]]:
    failed = {r["check"] for r in rep["results"] if r["status"] == "fail"}
    passed = {r["check"] for r in rep["results"] if r["status"] == "pass"} - failed
    return failed, passed


def test_faithful_emulator_passes_every_check_and_settings_are_restored(tmp_path, capsys) -> None:
    with emulator(tmp_path) as path:
        before = settings(path, [1, 2, 3])
        code, rep = conformance(path, tmp_path / "ro.json", "--ids", "1-3")
        assert code == 0 and rep["passed"] and rep["ids"] == [1, 2, 3] and not rep["write"]
        assert {r["check"] for r in rep["results"]} == READ_ONLY
        assert rep["counts"]["fail"] == 0
        table = capsys.readouterr().out
        assert table.splitlines()[0].split() == ["CHECK", "SERVO", "RESULT", "DETAIL"] and "0 failed" in table
        code, rep = conformance(path, tmp_path / "rw.json", "--ids", "1,2,40", "--write")
        assert code == 0, [r for r in rep["results"] if r["status"] != "pass"]
        expected = sum(2 if c.per_servo else 1 for c in cf.CHECKS)
        assert {r["check"] for r in rep["results"]} == ALL and rep["counts"] == {"pass": expected, "fail": 0,
                                                                                 "skip": 0}
        assert rep["not_answering"] == [40] and "no answer from [40]" in capsys.readouterr().out
        assert settings(path, [1, 2, 3]) == before


@pytest.mark.parametrize("fault, must_fail, must_pass", [
    ("reply_to_broadcast", {"broadcast_write_silent"}, ALL - {"broadcast_write_silent"}),
    ("stray_byte", {"one_status_packet"}, ALL - {"one_status_packet"}),
    ("echo", {"no_echo", "one_status_packet", "ping", "broadcast_ping_silent", "broadcast_write_silent"},
     {"bad_checksum"}),
    ("wrong_checksum", {"ping", "reply_checksum", "model_number", "read_length"},
     {"no_echo", "one_status_packet", "broadcast_ping_silent", "broadcast_read_silent", "absent_id_silent"}),
])
def test_faulty_emulator_fails_the_checks_for_its_fault(tmp_path, fault, must_fail, must_pass) -> None:
    with emulator(tmp_path, "--fault", fault) as path:
        code, rep = conformance(path, tmp_path / "r.json", "--ids", "1", "--write")
    failed, passed = outcome(rep)
    assert code == 1 and not rep["passed"]
    assert must_fail <= failed, f"{fault}: expected failures {must_fail - failed} passed"
    assert must_pass <= passed, f"{fault}: {must_pass - passed} should pass"
    if fault in ("reply_to_broadcast", "stray_byte"):
        assert failed == must_fail  # the fault is pinned to its own check


def test_bad_checksum_policy_silent_is_also_conformant(tmp_path) -> None:
    with emulator(tmp_path, "--bad-checksum", "silent") as path:
        code, rep = conformance(path, tmp_path / "r.json", "--ids", "1", "--check", "bad_checksum",
                                "--check", "ping")
    assert code == 0
    assert [(r["check"], r["detail"]) for r in rep["results"]][0] == ("bad_checksum", "ignored (silent)")


def test_cli_list_usage_errors_and_no_device(tmp_path, capsys) -> None:
    assert main(["conformance", "--list"]) == 0
    listed = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in listed] == [c.name for c in cf.CHECKS]
    assert main(["conformance", "--check", "nonsense", "--port", "/dev/null"]) == 2
    assert "unknown check" in capsys.readouterr().err
    assert main(["conformance", "--check", "sync_write", "--port", "/dev/null"]) == 2
    assert "add --write" in capsys.readouterr().err
    assert main(["conformance", "--ids", "1-999", "--port", "/dev/null"]) == 2
    assert main(["conformance", "--port", str(tmp_path / "no-such-port")]) == 3
    assert "cannot open" in capsys.readouterr().err
    with emulator(tmp_path, "--servos", "2") as path:
        assert main(["conformance", "--port", path, "--ids", "5-6", "--no-progress"]) == 3
        assert "no servo answered" in capsys.readouterr().err


def test_docs_describe_every_check() -> None:
    doc = (REPO / "docs" / "tools.md").read_text()
    assert [c.name for c in cf.CHECKS if f"| `{c.name}` |" not in doc] == []


def test_reply_splitter_accounts_for_every_byte_and_never_raises() -> None:
    from hypothesis import given, settings
    from hypothesis import strategies as st

    @settings(max_examples=300, deadline=None)
    @given(st.binary(max_size=80))
    def check(data: bytes) -> None:
        frames, rest = cf.split_packets(data)
        assert sum(map(len, frames)) + len(rest) == len(data)
        assert all(f[:2] == b"\xff\xff" and len(f) == f[3] + 4 for f in frames)

    check()
    status = bytes.fromhex("FF FF 01 03 00 20 DB")  # e-manual: present temperature 32 degrees C
    assert cf.split_packets(b"\x00" + status + b"\x00") == ([status], b"\x00\x00") and cf.checksum_ok(status)
    assert not cf.checksum_ok(status[:-1] + b"\xdc")
