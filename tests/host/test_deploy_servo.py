"""`maslam deploy --servo-config` on the emulator's bare Dynamixel bus (real pty, official dynamixel_sdk client)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from dynamixel_sdk import COMM_RX_TIMEOUT, COMM_SUCCESS

import helpers
from host import deploy as dp
from tools.cli import main

LATENCY = "60"  # ms: the emulator shares a small CI box with the SDK's busy-polling client; replies can lag
# (at 25 ms a CI run once lost five replies in a row to one read: a stall of over 250 ms)


def emulator(state: Path):
    return helpers.emulator("--state", str(state), runtime_dir=state.parent / "rt")


def sdk(path: str):
    return helpers.sdk_client(path, latency_ms=float(LATENCY))


def read(client, servo_id: int, addr: int, size: int) -> int:
    port, ph = client
    op = ph.read1ByteTxRx if size == 1 else ph.read2ByteTxRx
    value, result, _error = op(port, servo_id, addr)
    assert result == COMM_SUCCESS, f"servo {servo_id} addr {addr}: {ph.getTxRxResult(result)}"
    return value


def config(tmp_path: Path, servos: list[dict], defaults: dict | None = None, name: str = "servos") -> str:
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps({"format": "maslam-servo-config", "version": 1, "defaults": defaults or {},
                                "servos": servos}))
    return str(path)


def deploy(cfg: str, port: str, *extra: str) -> int:
    return main(["deploy", "--servo-config", cfg, "--port", port, "--scan", "1-24", "--no-progress",
                 "--latency-ms", LATENCY, *extra])


def test_servo_config_is_written_read_back_and_persists(tmp_path, capsys) -> None:
    servos = [{"id": i} for i in range(1, 19)]
    servos[0].update(cw_limit=200, ccw_limit=800)
    servos[1].update(status_return_level=1)
    servos[17].update(new_id=20, return_delay=10)
    cfg = config(tmp_path, servos, defaults={"return_delay": 0})
    state = tmp_path / "state"
    with emulator(state) as path:
        assert deploy(cfg, path) == 0
        out = capsys.readouterr().out
        assert "servo 1: cw_limit=200, ccw_limit=800, return_delay=0; read back OK" in out
        assert "servo 18 -> 20: return_delay=10, new_id=20; read back OK" in out
        assert deploy(cfg, path) == 0  # again: 18 already answers as 20, nothing left to write
        out = capsys.readouterr().out
        assert "servo 18 -> 20: already as configured" in out and "servo 1: already as configured" in out
    with emulator(state) as path, sdk(path) as client:  # a power cycle: EEPROM kept
        assert (read(client, 1, 6, 2), read(client, 1, 8, 2)) == (200, 800)
        assert [read(client, i, 5, 1) for i in (1, 2, 17, 20)] == [0, 0, 0, 10]
        assert read(client, 2, 16, 1) == 1 and read(client, 3, 16, 1) == 2
        port, ph = client
        assert ph.ping(port, 18)[1] == COMM_RX_TIMEOUT and ph.ping(port, 20)[1] == COMM_SUCCESS
        result, _ = ph.write1ByteTxRx(port, 2, 25, 1)  # level 1: a WRITE is no longer answered
        assert result == COMM_RX_TIMEOUT


def test_mismatching_bus_is_refused_unless_forced(tmp_path, capsys) -> None:
    with emulator(tmp_path / "state") as path:
        with sdk(path) as client:
            assert read(client, 1, 5, 1) == 250
        few = config(tmp_path, [{"id": i, "return_delay": 20} for i in (1, 2, 3)], name="few")
        assert deploy(few, path) == dp.WrongDevice.exit_code
        err = capsys.readouterr().err
        assert "not in" in err and "[4, 5," in err and "Nothing was written" in err
        missing = config(tmp_path, [{"id": i, "return_delay": 20} for i in [*range(1, 19), 23]], name="missing")
        assert deploy(missing, path) == dp.WrongDevice.exit_code
        assert "[23] do not answer" in capsys.readouterr().err
        wrong_model = config(tmp_path, [{"id": i, "model": 18 if i == 4 else 12} for i in range(1, 19)],
                             name="wrong_model")
        assert deploy(wrong_model, path) == dp.WrongDevice.exit_code
        assert "id 4 is model 12" in capsys.readouterr().err
        collide = config(tmp_path, [{"id": 1, "new_id": 5}])  # 5 is on the bus, not in the file
        assert deploy(collide, path, "--force") == dp.WrongDevice.exit_code  # never two servos on one id
        assert "already belong" in capsys.readouterr().err
        with sdk(path) as client:
            assert [read(client, i, 5, 1) for i in (1, 2, 3, 4)] == [250] * 4  # nothing was written
        assert deploy(missing, path, "--dry-run") == dp.WrongDevice.exit_code
        assert deploy(few, path, "--force") == 0
        out = capsys.readouterr().out
        assert "servo 3: return_delay=20" in out
        assert deploy(missing, path, "--force") == 0
        out = capsys.readouterr().out
        assert "servo 23: skipped (not on the bus)" in out and "servo 1: already as configured" in out
        with sdk(path) as client:
            assert [read(client, i, 5, 1) for i in (1, 3, 4, 18)] == [20] * 4


@pytest.mark.parametrize("doc, match", [
    ({"format": "maslam-servo-config", "version": 1, "servos": []}, "non-empty list"),
    ({"format": "other", "version": 1, "servos": [{"id": 1}]}, "maslam-servo-config"),
    ({"format": "maslam-servo-config", "version": 1, "servos": [{"id": 1, "speed": 3}]}, r"servos\[0\]: unknown"),
    ({"format": "maslam-servo-config", "version": 1, "servos": [{"id": 1, "cw_limit": 2000}]}, "0..1023"),
    ({"format": "maslam-servo-config", "version": 1, "servos": [{"id": 1, "cw_limit": 900, "ccw_limit": 100}]},
     "above ccw_limit"),
    ({"format": "maslam-servo-config", "version": 1, "servos": [{"id": 1}, {"id": 1}]}, "listed twice"),
    ({"format": "maslam-servo-config", "version": 1, "servos": [{"id": 1, "new_id": 2}, {"id": 2}]},
     "same id"),
    ({"format": "maslam-servo-config", "version": 1, "servos": [{"id": 1, "status_return_level": 0}]}, "1..2"),
])
def test_servo_config_errors_name_the_entry(doc, match) -> None:
    with pytest.raises(ValueError, match=match):
        dp.parse_servo_config(doc, "servos.json")


def test_cli_servo_config_usage_errors(tmp_path, capsys) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    assert main(["deploy", "--servo-config", str(bad), "--port", "/dev/null"]) == 2
    assert "bad.json:1:2: not JSON" in capsys.readouterr().err
    cfg = config(tmp_path, [{"id": 1}])
    assert main(["deploy", "--servo-config", cfg, "--port", "/dev/null", "--scan", "1-300"]) == 2
    assert main(["deploy", "m.json", "--servo-config", cfg]) == 2
    assert main(["deploy", "--servo-config", cfg, "--port", str(tmp_path / "none")]) == dp.NoDevice.exit_code
    assert "maslam controller --pty" in capsys.readouterr().err
