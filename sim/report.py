"""What a run leaves behind: `metrics.json`, `map.png` and the summary table printed at the end.

The map picture follows the paper's Figure 5: one colour per robot, brighter the higher a landmark's recency, an
arrow for each robot's pose estimate (and a thin one for its true pose), a circle for its target. The merged panel
colours each cell by the robot holding the highest recency for it.
"""

from __future__ import annotations

import json
import logging
import math
import os
from pathlib import Path

import cv2
import numpy as np

from bridge.atomic_file import atomic_write
from world.arena import GATE, WALL, Arena

# The paper's Table 1: (agents, arena) -> (accuracy, coverage, time to cover in s; 300 = not covered in 5:00)
PAPER_TABLE1 = {
    (1, "arena1"): (248, 2 / 6, 300), (1, "arena2"): (238, 1 / 7, 300), (1, "arena3"): (243, 0.5, 300),
    (2, "arena1"): (240, 3 / 6, 300), (2, "arena2"): (226, 3 / 7, 300), (2, "arena3"): (239, 0.5, 300),
}
# BGR colours per robot (the paper used yellow and purple), then more for larger teams
ROBOT_COLOURS = [(0, 220, 255), (220, 60, 200), (80, 220, 80), (255, 160, 40), (60, 60, 255), (200, 200, 200)]
CELL_PX = 24
# BGR colours of the LiDAR robots' layers (the dissertation's window): the last scan's returns, the robot's own
# line landmarks (EKF walls) and the walls it merged from its teammates
SCAN_COLOUR = (0, 0, 255)
WALL_COLOUR = (255, 255, 255)
TEAM_WALL_COLOUR = (255, 255, 0)

log = logging.getLogger(__name__)


atomic_write_bytes = atomic_write  # one atomic writer for every persisted file


def write_json(path: Path, obj: object) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode())


def write_png(path: Path, image: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise OSError(f"could not encode {path}")
    atomic_write_bytes(path, buf.tobytes())


def _panel(arena: Arena, title: str) -> np.ndarray:
    img = _static_panel(arena).copy()
    cv2.putText(img, title, (4, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (230, 230, 230), 1, cv2.LINE_AA)
    return img


_STATIC_PANELS: dict[tuple, np.ndarray] = {}  # the arena's grid drawn once (a video draws it every frame)


def _static_panel(arena: Arena, truth: bool = False) -> np.ndarray:
    """A panel's untitled background: the arena's cells, and (`truth`) its true obstacles filled grey. Drawn once
    per arena and kept (read-only): the video would otherwise redraw the same few hundred rectangles each frame."""
    key = (arena.grid.shape, arena.grid.tobytes(), truth)
    img = _STATIC_PANELS.get(key)
    if img is not None:
        return img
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
    if truth:
        _fill_boxes(img, arena.occupied(), np.array(ERROR_COLOURS["truth"], np.uint8))
    img.flags.writeable = False
    if len(_STATIC_PANELS) > 64:
        _STATIC_PANELS.clear()
    _STATIC_PANELS[key] = img
    return img


def _fill_boxes(img: np.ndarray, cells: np.ndarray, colours: np.ndarray) -> None:
    """Fill the inner box (2 px inside the edge) of every cell where `cells` is true with its colour (`colours`:
    one BGR, or one per cell as rows x cols x 3): the same pixels as a filled cv2.rectangle per cell, one slice
    assignment per mapped cell."""
    lo, hi = 2, CELL_PX - 2
    for r, c in np.argwhere(cells):
        y0, x0 = 22 + int(r) * CELL_PX, int(c) * CELL_PX
        img[y0 + lo:y0 + hi, x0 + lo:x0 + hi] = colours if colours.ndim == 1 else colours[r, c]


def _to_px(arena: Arena, x_m: float, y_m: float) -> tuple[int, int]:
    return (int(round(x_m / arena.cell_m * CELL_PX)), 22 + int(round((arena.height_m - y_m) / arena.cell_m * CELL_PX)))


def _fill_cells(img: np.ndarray, grid: np.ndarray, colour: tuple[int, int, int],
                mask: np.ndarray | None = None) -> None:
    """Every mapped cell in `colour`, brighter the fresher it is (by recency)."""
    grid = np.asarray(grid)
    cells = grid > 0
    if mask is not None:
        cells &= mask
    if not cells.any():
        return
    k = 0.35 + 0.65 * grid.astype(np.float64) / 255.0  # brightness by recency, as int(ch * k) per channel
    colours = (np.asarray(colour, np.float64)[None, None, :] * k[:, :, None]).astype(np.uint8)
    _fill_boxes(img, cells, colours)


def _arrow(img: np.ndarray, arena: Arena, pose: tuple[float, float, float], colour, thick: int) -> None:
    x, y, th = pose
    p0 = _to_px(arena, x, y)
    p1 = _to_px(arena, x + 0.3 * math.cos(th), y + 0.3 * math.sin(th))
    cv2.arrowedLine(img, p0, p1, colour, thick, cv2.LINE_AA, tipLength=0.3)


def render_maps(arena: Arena, robots: list[dict]) -> np.ndarray:
    """robots: dicts with name, grid (uint8), estimate (x, y, theta m/rad), truth, target (x, y) or None; a LiDAR
    robot's also scan ((N, 2) world-frame returns), walls and team_walls (world-frame segments ((x0, y0), (x1, y1)))
    drawn on its own panel."""
    panels = []
    for i, rb in enumerate(robots):
        img = _panel(arena, f"{rb['name']}")
        _fill_cells(img, rb["grid"], ROBOT_COLOURS[i % len(ROBOT_COLOURS)])
        _lidar_layers(img, arena, rb)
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
    panels.append(error_panel(arena, best))
    h, w = panels[0].shape[:2]
    out = np.full((h, len(panels) * (w + 8) - 8, 3), 20, np.uint8)  # the panels side by side, 8 px gaps
    for i, p in enumerate(panels):
        out[:, i * (w + 8): i * (w + 8) + w] = p
    return out


ERROR_COLOURS = {"truth": (120, 120, 120), "false_touching": (0, 150, 255), "false_alone": (40, 40, 255),
                 "missed": (255, 150, 40)}  # BGR: grey, orange, red, blue


def error_panel(arena: Arena, grid: np.ndarray) -> np.ndarray:
    """Where the team map is wrong, at a glance: true obstacles grey, a false obstacle touching one orange
    (fattening), a false obstacle on its own red, a missed obstacle a blue frame around its grey."""
    from world.score import wrong_cells

    truth = arena.occupied()
    split = wrong_cells(np.asarray(grid) > 0, truth)
    img = _static_panel(arena, truth=True).copy()  # the true obstacles, grey, drawn once per arena
    cv2.putText(img, f"errors: {int(split['false_touching'].sum())} fat, {int(split['false_alone'].sum())} "
                     f"alone, {int(split['missed'].sum())} missed", (4, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                (230, 230, 230), 1, cv2.LINE_AA)
    marked = split["missed"] | split["false_touching"] | split["false_alone"]
    for r, c in np.argwhere(marked):
        y0, x0 = 22 + int(r) * CELL_PX, int(c) * CELL_PX
        box = ((x0 + 2, y0 + 2), (x0 + CELL_PX - 3, y0 + CELL_PX - 3))
        if split["missed"][r, c]:
            cv2.rectangle(img, *box, ERROR_COLOURS["missed"], 2)
        for key in ("false_touching", "false_alone"):
            if split[key][r, c]:
                cv2.line(img, box[0], box[1], ERROR_COLOURS[key], 2, cv2.LINE_AA)
                cv2.line(img, (box[0][0], box[1][1]), (box[1][0], box[0][1]), ERROR_COLOURS[key], 2, cv2.LINE_AA)
    return img


def _lidar_layers(img: np.ndarray, arena: Arena, rb: dict) -> None:
    """Teammates' walls (thin), own line landmarks (thick), then the scan's returns as dots on top."""
    for key, colour, thick in (("team_walls", TEAM_WALL_COLOUR, 1), ("walls", WALL_COLOUR, 2)):
        for p0, p1 in rb.get(key) or ():
            cv2.line(img, _to_px(arena, *p0), _to_px(arena, *p1), colour, thick, cv2.LINE_AA)
    scan = rb.get("scan")
    if scan is not None:
        for x, y in np.asarray(scan).reshape(-1, 2):
            cv2.circle(img, _to_px(arena, float(x), float(y)), 1, SCAN_COLOUR, -1)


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
    method = metrics.get("method", "maslam")
    kind = "LiDAR robot(s)" if metrics.get("robot") == "lidar" else "robot(s)"
    rows.append((f"{method}, {agents} {kind}, {arena}", f"{metrics['accuracy_score']}/{metrics['accuracy_max']}",
                 str(metrics["blank_map_score"]), f"{metrics['coverage'] * 100:.2f} % ({metrics['clusters_found']}/"
                 f"{metrics['clusters_total']})", ours_time))
    if "wrong_cells" in metrics:
        rows.append(("  wrong cells (team map)", str(metrics["wrong_cells"]), "",
                     f"{metrics['false_touching']} false touching, {metrics['false_alone']} false alone",
                     f"{metrics['missed_obstacles']} missed"))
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


def coverage_plot(curves: dict[str, list[tuple[float, float]]], title: str, width: int = 640,
                  height: int = 360) -> np.ndarray:
    """Coverage (0..1) against simulated time, one line per label, drawn with OpenCV (no plotting library)."""
    img = np.full((height, width, 3), 255, np.uint8)
    left, right, top, bottom = 56, 150, 30, 40
    pw, ph = width - left - right, height - top - bottom
    t_max = max((t for c in curves.values() for t, _ in c), default=1.0) or 1.0
    cv2.rectangle(img, (left, top), (left + pw, top + ph), (0, 0, 0), 1)
    for k in range(0, 11, 2):
        y = top + ph - ph * k // 10
        cv2.line(img, (left - 4, y), (left + pw, y), (225, 225, 225) if k else (0, 0, 0), 1)
        cv2.putText(img, f"{k * 10}%", (8, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
    for k in range(6):
        x = left + pw * k // 5
        cv2.putText(img, f"{t_max * k / 5:.0f}s", (x - 12, top + ph + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.38,
                    (0, 0, 0), 1, cv2.LINE_AA)
    palette = [(200, 80, 30), (40, 140, 230), (60, 170, 60), (180, 60, 180), (30, 30, 200), (120, 120, 120)]
    for i, (label, curve) in enumerate(curves.items()):
        colour = palette[i % len(palette)]
        pts = [(left + int(pw * t / t_max), top + ph - int(ph * c)) for t, c in curve]
        if len(pts) > 1:
            cv2.polylines(img, [np.array(pts, np.int32)], False, colour, 2, cv2.LINE_AA)
        cv2.putText(img, label, (left + pw + 8, top + 14 + 16 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1,
                    cv2.LINE_AA)
    cv2.putText(img, title, (left, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return img


# H.264 encoders in the order tried: browsers and web pages play H.264 in yuv420p, not MPEG-4 Part 2
H264_ENCODERS = ("libx264", "libopenh264", "h264")
X264_PRESET = "veryfast"  # docs/speed.md: 18.9 -> 9.5 ms CPU a frame against x264's default ("medium")


def h264_encoder() -> str | None:
    """The first H.264 encoder the installed FFmpeg (through PyAV) has, or None."""
    import av

    for name in H264_ENCODERS:
        try:
            av.codec.Codec(name, "w")
        except Exception:  # noqa: BLE001 - PyAV raises different errors for unknown and unusable codecs
            continue
        return name
    return None


class MapVideo:
    """An MP4 of the maps being built: one frame per sampled instant, written to a temporary name, renamed at the
    end so a crashed run never leaves a file that looks complete.

    H.264 (yuv420p) through PyAV, because that is what plays everywhere; only where the FFmpeg build has no H.264
    encoder does it fall back to OpenCV's MPEG-4 Part 2, with a warning saying so."""

    def __init__(self, path: Path, fps: int = 10) -> None:
        self.path = Path(path)
        self.tmp = self.path.with_name(f".{self.path.stem}.partial.mp4")
        self.fps = fps
        self.writer: cv2.VideoWriter | None = None
        self.container = None
        self.stream = None
        self.frames = 0

    def _open(self, image: np.ndarray) -> None:
        h, w = image.shape[:2]
        self.size = (w - w % 2, h - h % 2)  # yuv420p halves the chroma planes: even sizes only
        encoder = h264_encoder()
        if encoder is not None:
            import av

            self.container = av.open(str(self.tmp), "w", format="mp4")
            self.stream = self.container.add_stream(encoder, rate=self.fps)
            self.stream.width, self.stream.height = self.size
            self.stream.pix_fmt = "yuv420p"
            if encoder == "libx264":  # maps change little between frames: half the CPU of the default, smaller files
                self.stream.options = {"preset": X264_PRESET}
            return
        log.warning("no H.264 encoder in this FFmpeg build: %s is MPEG-4 Part 2, which browsers may not play",
                    self.path)
        self.writer = cv2.VideoWriter(str(self.tmp), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, self.size)
        if not self.writer.isOpened():
            raise OSError(f"OpenCV cannot write MP4 video to {self.tmp}")

    def add(self, image: np.ndarray) -> None:
        if self.container is None and self.writer is None:
            self._open(image)
        image = np.ascontiguousarray(image[: self.size[1], : self.size[0]])
        if self.container is not None:
            import av

            frame = av.VideoFrame.from_ndarray(image, format="bgr24")
            for packet in self.stream.encode(frame):
                self.container.mux(packet)
        else:
            self.writer.write(image)
        self.frames += 1

    def close(self) -> None:
        if self.container is not None:
            for packet in self.stream.encode():  # flush the encoder's delayed frames
                self.container.mux(packet)
            self.container.close()
            self.container = None
            os.replace(self.tmp, self.path)
        elif self.writer is not None:
            self.writer.release()
            os.replace(self.tmp, self.path)
            self.writer = None
