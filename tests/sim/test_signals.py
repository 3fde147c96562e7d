"""SIGINT and SIGTERM on `maslam run`: stop at the next tick, score what was done, finish the video, leave no
socket folder, one line, exit 130 / 143 (issue 18). Real subprocesses, real signals."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import cv2
import pytest

from helpers import REPO


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signalled_run_writes_interrupted_metrics_and_cleans_up(tmp_path, sig, code):
    tmp = tmp_path / "tmp"  # the run's TMPDIR: where its Zenoh socket folder lives
    tmp.mkdir()
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "run", "--agents", "2", "--minutes", "5",
                             "--out", str(out), "--no-progress"], cwd=REPO, env=dict(os.environ, TMPDIR=str(tmp)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not (out / ".map.partial.mp4").exists():  # the mission is under way: its first sample was taken
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.05)
        time.sleep(1.0)
        assert [p.name for p in tmp.iterdir()], "the run has its socket folder"
        proc.send_signal(sig)
        sent = time.monotonic()
        stdout, stderr = proc.communicate(timeout=60)
        took = time.monotonic() - sent
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == code, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and f"interrupted by {signal.Signals(sig).name}" in lines[0], stderr
    assert "Traceback" not in stderr and stdout == ""
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["interrupted"] is True
    assert 1.0 <= metrics["sim_seconds"] < 300.0
    assert abs(metrics["sim_seconds"] * 1000 / 8 - round(metrics["sim_seconds"] * 1000 / 8)) < 1e-6, "at a tick"
    assert (out / "map.png").exists() and (out / "coverage.png").exists()
    assert not (out / ".map.partial.mp4").exists()
    video = cv2.VideoCapture(str(out / "map.mp4"))
    frames = int(video.get(cv2.CAP_PROP_FRAME_COUNT))
    video.release()
    assert frames >= int(metrics["sim_seconds"]) - 1, "the video is finished, one frame per simulated second"
    assert list(tmp.iterdir()) == [], "no socket folder left behind"
    assert took < 20.0


def test_a_signalled_experiment_stops_its_running_missions_and_writes_what_it_has(tmp_path):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    out = tmp_path / "exp"
    proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "experiment", "--agents", "1", "--arenas", "arena1",
                             "--seeds", "4", "--minutes", "10", "--jobs", "2", "--out", str(out), "--no-progress"],
                            cwd=REPO, env=dict(os.environ, TMPDIR=str(tmp)), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not any(p.name.startswith("maslam-zenoh-") for p in tmp.iterdir()):  # a worker's mission is built
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.05)
        time.sleep(3.0)
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 143, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "interrupted by SIGTERM" in lines[0] and "cut short" in lines[0], stderr
    runs = json.loads((out / "runs.json").read_text())
    cut = [r for r in runs if r.get("interrupted")]
    # 10 simulated minutes a run: long enough that the signal finds the missions running however fast they are
    assert cut and all(0 < r["sim_seconds"] < 600 for r in cut)
    assert len(runs) < 4, "the runs not started were dropped"
    assert not [p for p in tmp.iterdir() if p.name.startswith("maslam-zenoh-")], "no socket folder left"
