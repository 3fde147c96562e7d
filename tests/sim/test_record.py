"""The recorder watches and changes nothing; the live view is a real Foxglove WebSocket server a client can use."""

import json
import os
import struct
import subprocess
import sys
import time

import pytest
from websockets.sync.client import connect

from helpers import REPO
from sim.mission import Mission, MissionConfig
from sim.record import RunRecorder
from world.arena import load_arena


def _metrics(recorder, seed=5):
    mission = Mission(MissionConfig(arena=load_arena("arena1"), agents=2, minutes=0.25, seed=seed,
                                    deploy_interval_s=2.0, recorder=recorder))
    try:
        metrics = mission.run()
    finally:
        mission.close()
        if recorder is not None:
            recorder.close()
    return metrics


def test_recording_does_not_change_the_run(tmp_path):
    recorder = RunRecorder(tmp_path / "run.mcap")
    recorded = _metrics(recorder)
    plain = _metrics(None)
    assert recorded == plain
    assert recorder.counts["/Storm/camera"] > 0 and recorder.counts["/Rogue/team"] > 0, "it did record"
    assert (tmp_path / "run.mcap").stat().st_size > 10_000
    assert not list(tmp_path.glob(".*partial")), "the temporary file was renamed into place"


def _read_until(ws, done, timeout_s):
    deadline = time.monotonic() + timeout_s
    while not done():
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        try:
            yield ws.recv(timeout=left)
        except TimeoutError:
            return False
    return True


def test_live_view_serves_channels_and_messages(tmp_path):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "run", "--live", "--port", "0", "--live-speed", "4",
                             "--minutes", "0.5", "--no-mcap", "--no-video", "--no-progress", "--seed", "1",
                             "--out", str(tmp_path / "live")], cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith("Foxglove live view: ws://127.0.0.1:"), line + proc.stderr.read()
        url = line.split(": ", 1)[1].strip()
        with connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=20) as ws:
            channels: dict[str, int] = {}
            info = {}
            for raw in _read_until(ws, lambda: {"/Rogue/pose/true", "/Rogue/map"} <= channels.keys(), 60):
                if isinstance(raw, str):
                    msg = json.loads(raw)
                    if msg["op"] == "serverInfo":
                        info = msg
                    elif msg["op"] == "advertise":
                        channels.update({c["topic"]: c["id"] for c in msg["channels"]})
            assert {"/Rogue/pose/true", "/Rogue/map", "/arena", "/tf"} <= channels.keys()
            assert info.get("name") == "maslam"
            wanted = {1: "/Rogue/pose/true", 2: "/Rogue/map"}
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": sub, "channelId": channels[topic]} for sub, topic in wanted.items()]}))
            got: dict[int, int] = {}
            stamps = []
            for raw in _read_until(ws, lambda: set(got) == set(wanted), 60):
                if isinstance(raw, bytes) and raw[0] == 1:  # MessageData: opcode, subscription id, log time, payload
                    sub, log_ns = struct.unpack_from("<IQ", raw, 1)
                    got[sub] = got.get(sub, 0) + 1
                    stamps.append(log_ns)
            assert set(got) == set(wanted), f"messages per subscription: {got}"
            assert max(stamps) < 60 * 10**9, "simulated time, not the wall clock's epoch"
    finally:
        proc.kill()
        proc.wait(timeout=30)


def test_live_port_in_use_is_one_line_exit_2(tmp_path):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        proc = subprocess.run([sys.executable, "-m", "tools.cli", "run", "--live", "--port", str(port), "--minutes",
                               "0.1", "--out", str(tmp_path / "r"), "--no-progress"], cwd=REPO, capture_output=True,
                              text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert f"127.0.0.1:{port}" in proc.stderr


@pytest.mark.parametrize("argv", [["--port", "70000"], ["--live-speed", "0"]])
def test_live_bad_options_exit_2(argv):
    proc = subprocess.run([sys.executable, "-m", "tools.cli", "run", "--live", *argv], cwd=REPO,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
