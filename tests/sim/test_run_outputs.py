"""What `maslam run` leaves for other tools, read back with those tools' own readers: run.mcap (the mcap reader and
protobuf decoding of Foxglove's schemas), the ROS map_server maps, the TUM trajectories (evo) and map.mp4 (FFmpeg)."""

import json
import math
import subprocess
import sys
import zipfile
from pathlib import Path

import av
import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from helpers import REPO
from sim.export.foxglove_layout import layout_json
from tools.cli import main

MINUTES = 0.5
POSE_PERIOD_US = 80_000  # sim.record: every 10th 8 ms tick


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "r"
    assert main(["run", "--minutes", str(MINUTES), "--seed", "4", "--out", str(out), "--no-progress", "--mcap"]) == 0
    return out, json.loads((out / "metrics.json").read_text())


def _robot_topics(name):
    return {f"/{name}/pose/true": "foxglove.PoseInFrame", f"/{name}/pose/estimate": "foxglove.PoseInFrame",
            f"/{name}/pose/dead_reckoning": "foxglove.PoseInFrame", f"/{name}/particles": "foxglove.PointCloud",
            f"/{name}/map": "foxglove.Grid", f"/{name}/camera": "foxglove.CompressedImage",
            f"/{name}/detections": "foxglove.SceneUpdate", f"/{name}/servos": "foxglove.JointStates",
            f"/{name}/team": "maslam.TeamMessage", f"/{name}/counters": "maslam.Counters"}


def test_mcap_has_every_topic_with_foxglove_schemas(run):
    out, metrics = run
    expected = {"/arena": "foxglove.Grid", "/team/map": "foxglove.Grid", "/tf": "foxglove.FrameTransforms",
                "/events": "foxglove.Log", "/team/log": "foxglove.Log"}
    for rb in metrics["per_robot"]:
        expected.update(_robot_topics(rb["name"]))
    with open(out / "run.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta["maslam.run"]["seed"] == "4" and meta["maslam.run"]["arena"] == "arena1"
    got = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
    assert got == expected
    counts = summary.statistics.channel_message_counts
    for ch in summary.channels.values():
        assert counts.get(ch.id, 0) > 0, f"{ch.topic} has no messages"


def test_mcap_counts_follow_the_run_and_time_is_simulated(run):
    out, metrics = run
    end_us = int(MINUTES * 60e6)
    times: dict[str, list[int]] = {}
    last = -1
    with open(out / "run.mcap", "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            assert message.log_time >= last, f"{channel.topic}: log time went back"
            last = message.log_time
            times.setdefault(channel.topic, []).append(message.log_time)
    assert last <= end_us * 1000, "stamped in simulated time, not wall time"
    for rb in metrics["per_robot"]:
        name = rb["name"]
        deployed_us = int(round(rb["deployed_at_s"] * 1e6))
        first = -(-deployed_us // POSE_PERIOD_US)
        # every 80 ms tick before the end (the run ends at its last window boundary, before the tick due there)
        want = [k * POSE_PERIOD_US * 1000 for k in range(first, -(-end_us // POSE_PERIOD_US))]
        for topic in ("pose/true", "pose/estimate", "particles", "servos"):
            assert times[f"/{name}/{topic}"] == want, f"{name} {topic}: one per 80 ms while deployed"
        images = len(times[f"/{name}/camera"])
        # one image per frame the vision processed; the last may still be in the phone's pipeline at the end
        assert rb["frames_processed"] <= images <= rb["frames_processed"] + 1
        assert len(times[f"/{name}/detections"]) == images
        assert len(times[f"/{name}/map"]) == len(metrics["coverage_curve"]), "one map per scoring sample"
    assert len(times["/tf"]) == len(range(0, -(-end_us // POSE_PERIOD_US)))


def test_mcap_messages_decode_and_agree_with_metrics(run):
    out, metrics = run
    decoded: dict[str, list] = {}
    with open(out / "run.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, msg in reader.iter_decoded_messages(
                topics=["/arena", "/team/map", "/Rogue/map", "/Rogue/camera", "/Rogue/pose/true", "/tf",
                        "/Rogue/particles", "/Rogue/servos", "/events"]):
            decoded.setdefault(channel.topic, []).append((message.log_time, msg))
        team = [json.loads(m.data) for _s, ch, m in reader.iter_messages(topics=["/Rogue/team"])]
    arena_cells = {tuple(c) for c in metrics["arena_cells"]}
    _, arena = decoded["/arena"][-1]
    assert _grid_cells(arena) == arena_cells
    _, final_map = decoded["/Rogue/map"][-1]
    assert _grid_cells(final_map) == {tuple(c) for c in metrics["per_robot"][0]["map_cells"]}
    _, final_team = decoded["/team/map"][-1]
    assert _grid_cells(final_team) == {tuple(c) for c in metrics["team_map_cells"]}
    t, image = decoded["/Rogue/camera"][0]
    assert image.format == "jpeg" and image.data[:3] == b"\xff\xd8\xff"
    assert image.timestamp.seconds * 10**9 + image.timestamp.nanos == t
    _, pose = decoded["/Rogue/pose/true"][-1]
    assert pose.frame_id == "world" and 0 < pose.pose.position.x < 10
    _, cloud = decoded["/Rogue/particles"][-1]
    assert len(cloud.data) == cloud.point_stride * metrics["per_robot"][0]["particles_final"]
    _, servos = decoded["/Rogue/servos"][-1]
    assert [j.name for j in servos.joints] == [f"servo{i}" for i in range(1, 19)]
    assert all(abs(j.position) < math.radians(150) for j in servos.joints)
    frames = {tf.child_frame_id for _, m in decoded["/tf"] for tf in m.transforms}
    assert {"Rogue", "Rogue/estimate", "Rogue/camera", "Storm", "Storm/estimate", "Storm/camera"} <= frames
    events = [m.message for _, m in decoded["/events"] if m.name == "Rogue"]
    assert sum("MOTION_DONE" in e for e in events) == metrics["per_robot"][0]["motions_done"]
    sent = [row for row in team if row["direction"] == "sent"]
    assert len(sent) > 0 and all(row["sender"] == 0 and row["bytes"] > 0 for row in sent)
    assert max(row["bytes"] for row in sent) == metrics["per_robot"][0]["team_max_message_bytes"]


def test_shipped_layout_is_generated_and_names_recorded_topics(run):
    out, metrics = run
    names = [rb["name"] for rb in metrics["per_robot"]]
    shipped = (REPO / "docs" / "foxglove-layout.json").read_text()
    assert shipped == layout_json(names), "regenerate: python -m sim.export.foxglove_layout > docs/foxglove-layout.json"
    with open(out / "run.mcap", "rb") as f:
        recorded = {ch.topic for ch in make_reader(f).get_summary().channels.values()}
    named = set()

    def walk(node):
        if isinstance(node, dict):
            for key, value in node.items():
                if key == "topics":
                    named.update(value)
                elif key in ("imageTopic", "topicToRender"):
                    named.add(value)
                elif key == "value" and isinstance(value, str) and value.startswith("/"):
                    named.add(value.split(".", 1)[0])
                walk(value)
        elif isinstance(node, list):
            for item in node:
                walk(item)

    walk(json.loads(shipped))
    assert len(named) > 10 and named <= recorded, named - recorded


def _grid_cells(grid) -> set[tuple[int, int]]:
    cols = grid.column_count
    data = np.frombuffer(grid.data, np.uint8).reshape(-1, cols)
    rows = data.shape[0]
    return {(rows - 1 - int(r), int(c)) for r, c in np.argwhere(data > 0)}  # grid rows go north; ours go south


def _load_ros_map(yaml_path: Path) -> set[tuple[int, int]]:
    """map_server's reading of a trinary map: occupancy (255 - p) / 255 above occupied_thresh is occupied."""
    meta = yaml.safe_load(yaml_path.read_text())
    assert meta["mode"] == "trinary" and meta["negate"] == 0 and meta["origin"] == [0.0, 0.0, 0.0]
    raw = (yaml_path.parent / meta["image"]).read_bytes()
    magic, size, maxval, rest = raw.split(b"\n", 3)
    assert magic == b"P5" and maxval == b"255"
    cols, rows = (int(v) for v in size.split())
    pixels = np.frombuffer(rest, np.uint8).reshape(rows, cols)
    occupancy = (255 - pixels.astype(float)) / 255.0
    free = occupancy < meta["free_thresh"]
    occupied = occupancy > meta["occupied_thresh"]
    assert np.all(free | occupied), "no unknown cells in a recency map"
    return {(int(r), int(c)) for r, c in np.argwhere(occupied)}


def test_ros_maps_load_back_to_the_metrics_cells(run):
    out, metrics = run
    for rb in metrics["per_robot"]:
        assert rb["map_cells"], "a map with landmarks, or the comparison proves nothing"
        assert _load_ros_map(out / f"map_{rb['name']}.yaml") == {tuple(c) for c in rb["map_cells"]}
    assert _load_ros_map(out / "map_team.yaml") == {tuple(c) for c in metrics["team_map_cells"]}
    assert _load_ros_map(out / "map_truth.yaml") == {tuple(c) for c in metrics["arena_cells"]}
    meta = yaml.safe_load((out / "map_truth.yaml").read_text())
    assert meta["resolution"] == pytest.approx(0.25)


def test_evo_ape_matches_mean_pose_error(run, tmp_path):
    out, metrics = run
    evo_ape = Path(sys.executable).with_name("evo_ape")
    for rb in metrics["per_robot"]:
        name = rb["name"]
        for kind, metric in (("est", "mean_pose_error_m"), ("dr", "dead_reckoning_error_m")):
            result = tmp_path / f"{name}_{kind}.zip"
            subprocess.run([str(evo_ape), "tum", str(out / f"traj_true_{name}.tum"),
                            str(out / f"traj_{kind}_{name}.tum"), "--save_results", str(result), "--no_warnings"],
                           check=True, capture_output=True, timeout=120)
            with zipfile.ZipFile(result) as z:
                stats = json.loads(z.read("stats.json"))
            assert stats["mean"] == pytest.approx(rb[metric], abs=0.01), f"{name} {kind}"
            assert stats["mean"] > 0


def test_map_video_is_h264(run):
    out, _ = run
    with av.open(str(out / "map.mp4")) as container:
        stream = container.streams.video[0]
        assert stream.codec_context.name == "h264"
        assert stream.codec_context.pix_fmt == "yuv420p"
        assert stream.frames == int(MINUTES * 60)
