"""The phone camera's view of the arena: a fast column ray caster drawn with numpy and finished with OpenCV.

Why a ray caster: a run renders thousands of frames per robot, and the scene is a grid of boxes on a flat floor,
so one ray per image column (all columns stepped together through the grid) is exact for the scene and costs
about a millisecond.

Camera model (shared with `phone_app.vision`, which builds its lookup tables from it): column u is the vertical
plane at bearing beta(u) = atan((cx - u) / f) (left positive); on that plane a point at forward distance X
(= horizontal distance * cos beta) and height z appears at the row v where
    pitch + atan((v - cy) / f) = atan((h - z) / X),
the reference's monocular range formula. On the centre column this is the pinhole camera; off centre it is a
pinhole image whose verticals are kept vertical (the usual ray-caster projection), which both sides agree on.
Roll is applied afterwards as an image rotation about the centre, so the vision does not know it: sway is error.

Scene (heights chosen so the camera, 0.32 m up, sees over the walls and a crawling robot fits under a gate):
- floor: neutral grey; background above the arena: a dimmer neutral grey;
- wall cell: a dark box, floor to WALL_HEIGHT_M;
- gate cell: a light yellow lintel from GATE_CLEAR_M to GATE_TOP_M (crawl under it); what is behind shows below;
- border (outside the grid): near-white, BORDER_HEIGHT_M high, unsaturated, so the vision tells it from gates
  and never maps it;
- robots: vertical cylinders of ROBOT_RADIUS_M and ROBOT_HEIGHT_M in their own (saturated) colour.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

FREE, WALL, GATE = 0, 1, 2  # same codes as world.arena
BORDER = 3  # renderer-internal: outside the grid

WALL_HEIGHT_M = 0.30
GATE_CLEAR_M = 0.15
GATE_TOP_M = 0.25
BORDER_HEIGHT_M = 0.40
ROBOT_RADIUS_M = 0.09
ROBOT_HEIGHT_M = 0.36

# BGR colours (before exposure and noise).
FLOOR_BGR = (118, 126, 128)
BACKGROUND_BGR = (92, 96, 100)
WALL_BGR = (38, 36, 34)
GATE_BGR = (80, 210, 232)
BORDER_BGR = (228, 230, 226)
# Saturated colours far from the gate's yellow hue; the lead picks per robot.
ROBOT_COLOURS_BGR = ((40, 40, 205), (200, 100, 30), (50, 175, 40), (185, 50, 185))

_MAX_LAYERS = 6  # nearest non-free hits kept per column (walls hide what is behind them)


@dataclass(frozen=True)
class CameraModel:
    """Nokia 5500-like camera on the robot's head; intrinsics derived from the field of view."""

    width: int = 176
    height: int = 144
    hfov_deg: float = 52.0
    mount_height_m: float = 0.32
    pitch_down_deg: float = 20.0
    focal_px: float = field(init=False)
    cx: float = field(init=False)
    cy: float = field(init=False)

    def __post_init__(self) -> None:
        if self.width < 8 or self.height < 8 or not (10.0 < self.hfov_deg < 170.0):
            raise ValueError(f"CameraModel: bad geometry {self.width}x{self.height}, hfov {self.hfov_deg}")
        f = (self.width / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)
        object.__setattr__(self, "focal_px", f)
        object.__setattr__(self, "cx", (self.width - 1) / 2.0)
        object.__setattr__(self, "cy", (self.height - 1) / 2.0)

    @property
    def pitch_rad(self) -> float:
        return math.radians(self.pitch_down_deg)

    def column_bearings(self) -> np.ndarray:
        """Bearing of each column's plane, radians, left positive."""
        u = np.arange(self.width, dtype=np.float64)
        return np.arctan2(self.cx - u, self.focal_px)

    def row_of(self, forward_m, height_m, cam_height_m: float | None = None, pitch_rad: float | None = None):
        """Image row (float) of a point at forward distance X and height z."""
        h = self.mount_height_m if cam_height_m is None else cam_height_m
        p = self.pitch_rad if pitch_rad is None else pitch_rad
        ang = np.arctan2(h - np.asarray(height_m, dtype=np.float64), np.asarray(forward_m, dtype=np.float64))
        return self.cy + self.focal_px * np.tan(ang - p)

    def ground_forward_of_row(self, v, point_height_m: float = 0.0) -> np.ndarray:
        """Forward distance (m) of the point at height z seen at row v; inf at or above the horizon."""
        dep = self.pitch_rad + np.arctan((np.asarray(v, dtype=np.float64) - self.cy) / self.focal_px)
        drop = self.mount_height_m - point_height_m
        with np.errstate(divide="ignore"):
            out = np.where(dep > 1e-6, drop / np.tan(np.maximum(dep, 1e-6)), np.inf)
        return out

    def column_of_bearing(self, bearing_rad: float) -> float:
        return self.cx - self.focal_px * math.tan(bearing_rad)


DEFAULT_CAMERA = CameraModel()


def _cast_columns(grid: np.ndarray, cell_m: float, x: float, y: float, angles: np.ndarray, max_steps: int):
    """Step every column's ray through the grid (Amanatides-Woo), returning per step: kind, entry and exit distance.

    Coordinates: grid column c spans x in [c*cell, (c+1)*cell]; row r spans y from the top (row 0 = north).
    Outside the grid is BORDER; a ray stops there.
    """
    rows, cols = grid.shape
    n = angles.shape[0]
    gx = x / cell_m
    gy = (rows * cell_m - y) / cell_m  # grid-down coordinate (row direction)
    dx = np.cos(angles)
    dy = -np.sin(angles)  # row index grows southward
    ci = np.full(n, math.floor(gx), dtype=np.int64)
    ri = np.full(n, math.floor(gy), dtype=np.int64)
    step_c = np.where(dx > 0, 1, -1)
    step_r = np.where(dy > 0, 1, -1)
    with np.errstate(divide="ignore"):
        t_dc = np.where(dx != 0, np.abs(1.0 / dx), np.inf)
        t_dr = np.where(dy != 0, np.abs(1.0 / dy), np.inf)
    frac_c = gx - math.floor(gx)
    frac_r = gy - math.floor(gy)
    t_c = np.where(dx > 0, (1.0 - frac_c) * t_dc, frac_c * t_dc)
    t_r = np.where(dy > 0, (1.0 - frac_r) * t_dr, frac_r * t_dr)
    t_now = np.zeros(n)
    kinds = np.zeros((max_steps, n), dtype=np.int8)
    t_in = np.zeros((max_steps, n))
    t_out = np.zeros((max_steps, n))
    alive = np.ones(n, dtype=bool)
    for k in range(max_steps):
        inside = (ri >= 0) & (ri < rows) & (ci >= 0) & (ci < cols)
        # np.minimum/np.maximum, not np.clip: the same integers; np.clip's own checks cost more on 176 of them
        kind = np.where(inside, grid[np.minimum(np.maximum(ri, 0), rows - 1), np.minimum(np.maximum(ci, 0), cols - 1)],
                        BORDER)
        t_next = np.minimum(t_c, t_r)
        kinds[k] = np.where(alive, kind, FREE)
        t_in[k] = t_now
        t_out[k] = np.where(kind == BORDER, t_now + 1.0, t_next)
        alive &= kind != BORDER
        if not alive.any():
            kinds = kinds[: k + 1]
            t_in = t_in[: k + 1]
            t_out = t_out[: k + 1]
            break
        go_c = t_c < t_r
        t_now = t_next
        ci = np.where(go_c, ci + step_c, ci)
        ri = np.where(go_c, ri, ri + step_r)
        t_c = np.where(go_c, t_c + t_dc, t_c)
        t_r = np.where(go_c, t_r, t_r + t_dr)
    return kinds, t_in * cell_m, t_out * cell_m


def render(
    arena,
    camera_pose: Sequence[float],
    robots: Sequence[tuple[float, float, Sequence[int]]] = (),
    rng: np.random.Generator | None = None,
    blur: float = 0.0,
    camera: CameraModel = DEFAULT_CAMERA,
    noise_sigma: float = 3.0,
    exposure_range: float = 0.12,
) -> np.ndarray:
    """Draw one BGR uint8 frame (camera.height, camera.width, 3).

    camera_pose: (x, y, z, yaw, pitch, roll) in metres/radians; pitch is the camera's absolute nose-down pitch (the
    mission passes CameraModel.pitch_rad + the body's sway); roll > 0 = leaning right (Body.camera_pose), so the
    scene turns counter-clockwise.
    blur: 0..1, motion blur strength while stepping (kernel up to 9 px in a random direction).
    rng drives noise, exposure and blur direction; None = noise-free frame.
    robots: other robots (x, y, bgr); a robot at the camera's own position is skipped.
    """
    if len(camera_pose) != 6:
        raise ValueError(f"render: camera_pose must be (x, y, z, yaw, pitch, roll), got {camera_pose!r}")
    x, y, z, yaw, pitch, roll = (float(v) for v in camera_pose)
    if not all(math.isfinite(v) for v in (x, y, z, yaw, pitch, roll)):
        raise ValueError(f"render: camera_pose must be finite, got {camera_pose!r}")
    grid = np.asarray(arena.grid)
    cell = float(arena.cell_m)
    W, H = camera.width, camera.height
    f = camera.focal_px
    bearings = camera.column_bearings()
    cosb = np.cos(bearings)
    kinds, d_in, d_out = _cast_columns(grid, cell, x, y, yaw + bearings, grid.shape[0] + grid.shape[1] + 4)

    # Keep the nearest _MAX_LAYERS non-free hits per column.
    order = np.argsort(kinds == FREE, axis=0, kind="stable")[:_MAX_LAYERS]
    lay_kind = np.take_along_axis(kinds, order, axis=0).astype(np.int64)
    lay_in = np.take_along_axis(d_in, order, axis=0) * cosb
    lay_out = np.take_along_axis(d_out, order, axis=0) * cosb
    lay_bot = np.where(lay_kind == GATE, GATE_CLEAR_M, 0.0)
    lay_top = np.select([lay_kind == WALL, lay_kind == GATE, lay_kind == BORDER], [WALL_HEIGHT_M, GATE_TOP_M,
                                                                                   BORDER_HEIGHT_M], 0.0)
    colours = np.array([FLOOR_BGR, WALL_BGR, GATE_BGR, BORDER_BGR], dtype=np.float64)
    lay_col = colours[lay_kind]  # (L, W, 3)

    # Robots: vertical cylinders, one layer each.
    rob_layers = []
    for rx, ry, bgr in robots:
        ddx, ddy = float(rx) - x, float(ry) - y
        if ddx * ddx + ddy * ddy < 1e-4:
            continue
        ang = yaw + bearings
        ux, uy = np.cos(ang), np.sin(ang)
        t_mid = ddx * ux + ddy * uy
        perp2 = ddx * ddx + ddy * ddy - t_mid * t_mid
        hit = (perp2 < ROBOT_RADIUS_M ** 2) & (t_mid > 0)
        t_hit = t_mid - np.sqrt(np.maximum(ROBOT_RADIUS_M ** 2 - perp2, 0.0))
        t_back = t_mid + np.sqrt(np.maximum(ROBOT_RADIUS_M ** 2 - perp2, 0.0))
        rob_layers.append((np.where(hit, t_hit * cosb, np.inf), t_back * cosb, np.array(bgr, dtype=np.float64)))

    v = np.arange(H, dtype=np.float64)[:, None]
    dep_rows = pitch + np.arctan((v - camera.cy) / f)  # (H, 1) actual pitch
    horizon = dep_rows > 0

    def rows_span(d_near, d_far, z_bot, z_top):
        # top row: the far top edge if the camera is above the top, else the near top edge
        top_near = camera.cy + f * np.tan(np.arctan2(z - z_top, d_near) - pitch)
        top_far = camera.cy + f * np.tan(np.arctan2(z - z_top, d_far) - pitch)
        top = np.where(z > z_top, top_far, top_near)
        bot = camera.cy + f * np.tan(np.arctan2(z - z_bot, d_near) - pitch)
        return top, bot

    layers = []
    for k in range(lay_kind.shape[0]):
        valid = lay_kind[k] != FREE
        near = np.where(valid, np.maximum(lay_in[k], 1e-3), np.inf)
        layers.append((near, np.maximum(lay_out[k], 1e-3), lay_bot[k], lay_top[k], lay_col[k], valid))
    for near, far, col in rob_layers:
        valid = np.isfinite(near)
        layers.append((np.where(valid, np.maximum(near, 1e-3), np.inf), np.maximum(far, 1e-3), 0.0, ROBOT_HEIGHT_M,
                       np.broadcast_to(col, (W, 3)), valid))
    # Painter's algorithm per column, far first, painting layer numbers; colours are gathered once at the end.
    base = np.where(horizon[..., None], np.array(FLOOR_BGR, np.float32), np.array(BACKGROUND_BGR, np.float32))
    img = np.broadcast_to(base, (H, W, 3)).copy()
    if layers:
        nears = np.stack([lay[0] for lay in layers])  # (L, W)
        rank = np.argsort(-nears, axis=0, kind="stable")
        spans = [rows_span(np.where(np.isfinite(lay[0]), lay[0], 1.0), lay[1], lay[2], lay[3]) for lay in layers]
        tops_a = np.stack([t for t, _ in spans])
        bots_a = np.stack([b for _, b in spans])
        valid_a = np.stack([lay[5] for lay in layers])
        cols_a = np.stack([lay[4] for lay in layers]).astype(np.float32)  # (L, W, 3)
        lid = np.full((H, W), -1, dtype=np.int16)
        for j in range(len(layers)):
            idx = rank[j]  # layer index per column at this depth rank
            ok = np.take_along_axis(valid_a, idx[None], 0)[0]
            if not ok.any():
                continue
            t = np.take_along_axis(tops_a, idx[None], 0)[0]
            b = np.take_along_axis(bots_a, idx[None], 0)[0]
            mask = ok[None, :] & (v >= t[None, :]) & (v <= b[None, :])
            lid = np.where(mask, idx[None, :].astype(np.int16), lid)
        painted = lid >= 0
        cols_idx = np.broadcast_to(np.arange(W), (H, W))
        img[painted] = cols_a[lid[painted], cols_idx[painted]]

    if rng is not None:
        # Floor texture: low-contrast speckle so a real blob extractor has something to ignore.
        speckle = rng.standard_normal((H, W, 1), dtype=np.float32) * np.float32(4.0)
        img += speckle * (horizon[..., None] & ~painted[..., None] if layers else horizon[..., None])
    out = np.clip(img, 0, 255).astype(np.uint8)
    if abs(roll) > 1e-6:
        rot = cv2.getRotationMatrix2D((camera.cx, camera.cy), math.degrees(roll), 1.0)
        out = cv2.warpAffine(out, rot, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    if blur > 0.0:
        length = int(round(min(1.0, float(blur)) * 9))
        if length >= 2:
            theta = rng.uniform(0, math.pi) if rng is not None else math.pi / 2
            kernel = np.zeros((length, length), dtype=np.float32)
            c0 = (length - 1) / 2.0
            cv2.line(kernel, (int(round(c0 - c0 * math.cos(theta))), int(round(c0 - c0 * math.sin(theta)))),
                     (int(round(c0 + c0 * math.cos(theta))), int(round(c0 + c0 * math.sin(theta)))), 1.0, 1)
            kernel /= kernel.sum()
            out = cv2.filter2D(out, -1, kernel, borderType=cv2.BORDER_REPLICATE)
    if rng is not None:
        gain = 1.0 + rng.uniform(-exposure_range, exposure_range)
        noise = rng.standard_normal(out.shape, dtype=np.float32) * np.float32(noise_sigma)
        noisy = out.astype(np.float32) * np.float32(gain) + noise
        out = np.clip(noisy + 0.5, 0, 255).astype(np.uint8)
    return out
