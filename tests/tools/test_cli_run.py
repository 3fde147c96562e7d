"""`maslam run` as a user calls it: files written, foreign arenas loaded, bad input answered with exit code 2."""

import json

import cv2
import numpy as np

from tools.cli import main


def test_run_writes_metrics_and_map(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "--minutes", "0.2", "--seed", "2", "--out", str(out), "--no-progress"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["arena"] == "arena1" and m["agents"] == 2 and m["seed"] == 2 and m["sim_seconds"] == 12.0
    image = cv2.imread(str(out / "map.png"))
    assert image is not None and image.shape[1] > image.shape[0] * 2, "per-robot panels and the merged one"
    text = capsys.readouterr().out
    assert "paper, 2 robot(s), arena1" in text and "maslam, 2 robot(s), arena1" in text


def test_run_loads_text_arena_written_by_someone_else(tmp_path):
    arena = tmp_path / "theirs.txt"
    arena.write_text("; someone else's arena\nname: theirs\n" + "\n".join(
        ["........", "..W.....", "......G.", "........", "...WW...", "........", ".S......", "........"]) + "\n")
    out = tmp_path / "run"
    assert main(["run", "--arena", str(arena), "--agents", "1", "--minutes", "0.1", "--out", str(out),
                 "--no-progress"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["arena"] == "theirs" and m["accuracy_max"] == 64 and m["clusters_total"] == 3


def test_run_loads_png_arena(tmp_path):
    rgb = np.full((10, 12, 3), 255, np.uint8)
    rgb[2, 3] = rgb[2, 4] = (0, 0, 0)
    rgb[6, 8] = (255, 255, 0)
    rgb[8, 1] = (0, 255, 0)
    path = tmp_path / "lab.png"
    cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    out = tmp_path / "run"
    assert main(["run", "--arena", str(path), "--agents", "1", "--minutes", "0.1", "--out", str(out),
                 "--no-progress"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["accuracy_max"] == 120 and m["clusters_total"] == 2


def test_bad_arena_exit_code_2(tmp_path, capsys):
    bad = tmp_path / "bad.txt"
    bad.write_text("S..\n.X.\n")
    assert main(["run", "--arena", str(bad), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "bad.txt:2:2" in err and "unexpected character 'X'" in err


def test_bad_arguments_exit_code_2(capsys):
    for argv in (["run", "--agents", "0"], ["run", "--minutes", "-1"], ["run", "--minutes", "nan"],
                 ["run", "--seed", "x"]):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code
        assert code == 2, argv


def test_run_method_paper_with_a_feature_and_stop_when_covered(tmp_path):
    out = tmp_path / "run"
    assert main(["run", "--method", "paper", "--with", "faces", "--with", "border", "--stop-when-covered",
                 "--agents", "1", "--minutes", "0.1", "--no-video", "--out", str(out), "--no-progress"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["method"] == "paper+border+faces" and m["features"] == ["border", "faces"]
    assert m["stopped_when_covered"] is False and m["sim_seconds"] == 6.0
    for key in ("wrong_cells", "false_touching", "false_alone", "missed_obstacles"):
        assert isinstance(m[key], int)
    assert m["false_touching"] + m["false_alone"] + m["missed_obstacles"] == (256 - m["accuracy_score"]) // 2


def test_unknown_feature_is_a_usage_error(capsys):
    try:
        code = main(["run", "--with", "telepathy"])
    except SystemExit as exc:
        code = exc.code
    assert code == 2 and "telepathy" in capsys.readouterr().err
