"""What a run leaves behind: `metrics.json`, `map.png` and the summary table printed at the end.

The map picture follows the paper's Figure 5: one colour per robot, brighter the higher a landmark's recency, an
arrow for each robot's pose estimate (and a thin one for its true pose), a circle for its target. The merged panel
colours each cell by the robot holding the highest recency for it.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

import cv2
import numpy as np

from world.arena import GATE, WALL, Arena

# The paper's Table 1: (agents, arena) -> (accuracy, coverage, time to cover in s; 300 = not covered in 5:00)
PAPER_TABLE1 = {
    (1, "arena1"): (248, 2 / 6, 300), (1, "arena2"): (238, 1 / 7, 300), (1, "arena3"): (243, 0.5, 300),
    (2, "arena1"): (240, 3 / 6, 300), (2, "arena2"): (226, 3 / 7, 300), (2, "arena3"): (239, 0.5, 300),
}
# BGR colours per robot (the paper used yellow and purple), then more for larger teams
ROBOT_COLOURS = [(0, 220, 255), (220, 60, 200), (80, 220, 80), (255, 160, 40), (60, 60, 255), (200, 200, 200)]
CELL_PX = 24


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write via a temporary file in the same folder and rename: readers never see half a file."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path: Path, obj: object) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode())


def write_png(path: Path, image: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise OSError(f"could not encode {path}")
    atomic_write_bytes(path, buf.tobytes())


def _panel(arena: Arena, title: str) -> np.ndarray:
    h, w = arena.rows * CELL_PX, arena.cols * CELL_PX
    img = np.full((h + 22, w, 3), 40, np.uint8)
    for r in range(arena.rows):
        for c in range(arena.cols):
            y0, x0 = 22 + r * CELL_PX, c * CELL_PX
            kind = arena.grid[r, c]
            edge = (90, 90, 90) if kind == WALL else (150, 150, 110) if kind == GATE else (55, 55, 55)
            cv2.rectangle(img, (x0, y0), (x0 + CELL_PX - 1, y0 + CELL_PX - 1), edge, 1 if kind else 1)
            if kind:
                cv2.line(img, (x0 + 3, y0 + 3), (x0 + CELL_PX - 4, y0 + CELL_PX - 4), edge, 1)
    cv2.putText(img, title, (4, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (230, 230, 230), 1, cv2.LINE_AA)
    return img


def _to_px(arena: Arena, x_m: float, y_m: float) -> tuple[int, int]:
    return (int(round(x_m / arena.cell_m * CELL_PX)), 22 + int(round((arena.height_m - y_m) / arena.cell_m * CELL_PX)))


def _fill_cells(img: np.ndarray, grid: np.ndarray, colour: tuple[int, int, int],
                mask: np.ndarray | None = None) -> None:
    rows, cols = grid.shape
    for r in range(rows):
        for c in range(cols):
            v = int(grid[r, c])
            if v <= 0 or (mask is not None and not mask[r, c]):
                continue
            k = 0.35 + 0.65 * v / 255.0  # brightness by recency
            col = tuple(int(ch * k) for ch in colour)
            y0, x0 = 22 + r * CELL_PX, c * CELL_PX
            cv2.rectangle(img, (x0 + 2, y0 + 2), (x0 + CELL_PX - 3, y0 + CELL_PX - 3), col, -1)


def _arrow(img: np.ndarray, arena: Arena, pose: tuple[float, float, float], colour, thick: int) -> None:
    x, y, th = pose
    p0 = _to_px(arena, x, y)
    p1 = _to_px(arena, x + 0.3 * math.cos(th), y + 0.3 * math.sin(th))
    cv2.arrowedLine(img, p0, p1, colour, thick, cv2.LINE_AA, tipLength=0.3)


def render_maps(arena: Arena, robots: list[dict]) -> np.ndarray:
    """robots: dicts with name, grid (uint8), estimate (x, y, theta m/rad), truth, target (x, y) or None."""
    panels = []
    for i, rb in enumerate(robots):
        img = _panel(arena, f"{rb['name']}")
        _fill_cells(img, rb["grid"], ROBOT_COLOURS[i % len(ROBOT_COLOURS)])
        _decorate(img, arena, rb)
        panels.append(img)
    merged = _panel(arena, "team (merged)")
    stack = np.stack([rb["grid"] for rb in robots])
    owner = np.argmax(stack, axis=0)
    best = stack.max(axis=0)
    for i in range(len(robots)):
        _fill_cells(merged, best, ROBOT_COLOURS[i % len(ROBOT_COLOURS)], mask=owner == i)
    for rb in robots:
        _decorate(merged, arena, rb)
    panels.append(merged)
    gap = np.full((panels[0].shape[0], 8, 3), 20, np.uint8)
    row = []
    for p in panels:
        row += [p, gap]
    return np.hstack(row[:-1])


def _decorate(img: np.ndarray, arena: Arena, rb: dict) -> None:
    if rb.get("target") is not None:
        cv2.circle(img, _to_px(arena, *rb["target"]), 7, (60, 60, 230), 2, cv2.LINE_AA)
    if rb.get("truth") is not None:
        _arrow(img, arena, rb["truth"], (160, 160, 160), 1)
    if rb.get("estimate") is not None:
        _arrow(img, arena, rb["estimate"], (255, 170, 60), 2)


def summary_table(metrics: dict) -> str:
    """Our numbers beside the paper's Table 1 row for the same agent count and arena (when there is one)."""
    arena = metrics["arena"]
    agents = metrics["agents"]
    t = metrics["time_to_cover_s"]
    rows = [("", "accuracy", "blank map", "coverage", "time to cover")]
    ours_time = f"{t:.1f} s" if t is not None else f"not in {metrics['sim_seconds']:.0f} s"
    rows.append((f"maslam, {agents} robot(s), {arena}", f"{metrics['accuracy_score']}/{metrics['accuracy_max']}",
                 str(metrics["blank_map_score"]), f"{metrics['coverage'] * 100:.2f} % ({metrics['clusters_found']}/"
                 f"{metrics['clusters_total']})", ours_time))
    for rb in metrics["per_robot"]:
        if rb["pose_error_m"] is None:
            pose = "never deployed"
        else:
            pose = f"pose err {rb['pose_error_m']:.2f} m (mean {rb['mean_pose_error_m']:.2f})"
        rows.append((f"  {rb['name']} (own map)", str(rb["accuracy_score"]), "", f"{rb['coverage'] * 100:.2f} %",
                     pose))
    for (n, a), (acc, cov, tt) in PAPER_TABLE1.items():
        if a == arena:
            rows.append((f"paper, {n} robot(s), {a}", str(acc), "", f"{cov * 100:.2f} %",
                         "5:00 (not covered)" if tt >= 300 else f"{tt} s"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(r[i].ljust(widths[i]) for i in range(len(r))) for r in rows]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)
