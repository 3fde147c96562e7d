"""The recorder watches and changes nothing; the live view is a real Foxglove WebSocket server a client can use."""

import json
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from websockets.sync.client import connect

from helpers import REPO, with_key
from sim.mission import Mission, MissionConfig
from sim.record import RunRecorder
from world.arena import load_arena

# Not `-m tools.cli`: as __main__ its UsageError would be a different class from tools.cli.UsageError.
MASLAM = [sys.executable, "-c", "import sys; from tools.cli import main; sys.exit(main())"]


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


def _watch(url: str, name: str) -> None:
    """Connect as Foxglove does, see the channels advertised, subscribe to a pose and a map topic, get messages."""
    pose, grid = f"/{name}/pose/true", f"/{name}/map"
    with connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=20) as ws:
        channels: dict[str, int] = {}
        info = {}
        for raw in _read_until(ws, lambda: {pose, grid, "/arena", "/tf"} <= channels.keys(), 90):
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg["op"] == "serverInfo":
                    info = msg
                elif msg["op"] == "advertise":
                    channels.update({c["topic"]: c["id"] for c in msg["channels"]})
        assert {pose, grid, "/arena", "/tf"} <= channels.keys(), sorted(channels)
        assert info.get("name") == "maslam"
        wanted = {1: pose, 2: grid}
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
        assert max(stamps) < 120 * 10**9, "simulated time, not the wall clock's epoch"


def test_live_view_serves_channels_and_messages(tmp_path):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([*MASLAM, "run", "--live", "--port", "0", "--live-speed", "4",
                             "--minutes", "0.5", "--no-mcap", "--no-video", "--no-progress", "--seed", "1",
                             "--out", str(tmp_path / "live")], cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith("Foxglove live view: ws://127.0.0.1:"), line + proc.stderr.read()
        _watch(line.split(": ", 1)[1].strip(), "Rogue")
    finally:
        proc.kill()
        proc.wait(timeout=30)


def test_live_port_in_use_is_one_line_exit_2(tmp_path):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        proc = subprocess.run([*MASLAM, "run", "--live", "--port", str(port), "--minutes",
                               "0.1", "--out", str(tmp_path / "r"), "--no-progress"], cwd=REPO, capture_output=True,
                              text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert f"127.0.0.1:{port}" in proc.stderr


@pytest.mark.parametrize("argv", [["--port", "70000"], ["--live-speed", "0"]])
def test_live_bad_options_exit_2(argv):
    proc = subprocess.run([*MASLAM, "run", "--live", *argv], cwd=REPO,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr


def test_world_live_and_recorded(tmp_path):
    """`maslam world --live` with one `maslam robot`: the world's topics served live and written to run.mcap."""
    from mcap.reader import make_reader

    sockets = Path(tempfile.mkdtemp(prefix="mw-"))
    endpoint = f"unixsock-stream/{sockets / 'w.sock'}"
    env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(REPO))
    out = tmp_path / "world"
    world = subprocess.Popen([*MASLAM, *with_key(["world", "--listen", endpoint, "--agents", "1", "--minutes", "1",
                                                 "--live", "--port", "0", "--no-video", "--out", str(out), "--realm",
                                                 "fox"])], cwd=REPO, env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    robot = None
    try:
        line = world.stdout.readline()
        assert line.startswith("Foxglove live view: ws://127.0.0.1:"), line
        assert world.stdout.readline().startswith("unixsock-stream/")
        robot = subprocess.Popen([*MASLAM, *with_key(["robot", "--name", "scout", "--connect", endpoint, "--realm",
                                                      "fox"])],
                                 cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        _watch(line.split(": ", 1)[1].strip(), "scout")
        assert world.wait(timeout=120) == 0, world.stderr.read()[-2000:]
    finally:
        for p in (world, robot):
            if p is not None and p.poll() is None:
                p.kill()
            if p is not None:
                p.wait(timeout=30)
        shutil.rmtree(sockets, ignore_errors=True)
    with open(out / "run.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
        times = [m.log_time for _s, _c, m in reader.iter_messages(topics=["/scout/pose/true"])]
    assert {"/arena": "foxglove.Grid", "/scout/map": "foxglove.Grid", "/team/map": "foxglove.Grid",
            "/scout/pose/true": "foxglove.PoseInFrame", "/scout/pose/estimate": "foxglove.PoseInFrame",
            "/scout/camera": "foxglove.CompressedImage", "/tf": "foxglove.FrameTransforms"}.items() <= topics.items()
    assert times and times == sorted(times) and times[-1] <= 60 * 10**9  # the 1 simulated minute


def test_mcap_that_cannot_be_written_is_one_line_exit_2(tmp_path):
    out = tmp_path / "r"
    (out / ".run.mcap.partial").mkdir(parents=True)  # in the way of the recording's temporary file
    proc = subprocess.run([*MASLAM, "run", "--minutes", "0.05", "--out", str(out), "--no-progress"], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert "run.mcap" in proc.stderr


def test_live_is_paced_to_live_speed():
    """3 simulated seconds at a quarter of real time: the last paced instant (2.96 s, the last 80 ms pose tick) is
    due 11.84 s after the first, so the run takes at least that long (unpaced, a few seconds)."""
    recorder = RunRecorder(None, live_port=0, live_speed=0.25)
    mission = Mission(MissionConfig(arena=load_arena("arena1"), agents=1, minutes=0.05, seed=2, recorder=recorder))
    try:
        started = time.monotonic()
        mission.run()
        took = time.monotonic() - started
    finally:
        mission.close()
        recorder.close()
    assert 11.8 <= took < 40.0
