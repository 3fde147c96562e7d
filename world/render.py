"""The phone camera's view of the arena: a fast column ray caster drawn with numpy and finished with OpenCV.

Why a ray caster: a run renders thousands of frames per robot, and the scene is a grid of boxes on a flat floor,
so one ray per image column (all columns' walks through the grid computed together) is exact for the scene and
costs about a millisecond noise-free; the scene is painted as uint8 palette codes and coloured by look-up tables,
and only the speckle, exposure and noise are float32 arithmetic (docs/speed.md, "The camera pipeline").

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

import functools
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


@functools.lru_cache(maxsize=8)
def _camera_tables(camera: CameraModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-camera constants of every frame, computed once: column bearings, their cosines, the rows' angles.

    Why: they were recomputed per frame; cached, they are the same float64 values (same expressions on the same
    inputs), so frames do not change.
    """
    bearings = camera.column_bearings()
    bearings.flags.writeable = False
    cosb = np.cos(bearings)
    cosb.flags.writeable = False
    v = np.arange(camera.height, dtype=np.float64)[:, None]
    row_atan = np.arctan((v - camera.cy) / camera.focal_px)  # (H, 1): add the pitch to get each row's depression
    row_atan.flags.writeable = False
    return bearings, cosb, row_atan


def _cast_columns(grid: np.ndarray, cell_m: float, x: float, y: float, angles: np.ndarray, max_steps: int):
    """Step every column's ray through the grid (Amanatides-Woo), returning per step: kind, entry and exit distance.

    Coordinates: grid column c spans x in [c*cell, (c+1)*cell]; row r spans y from the top (row 0 = north).
    Outside the grid is BORDER; a ray stops there (later steps of that column are FREE).

    Why it is written without a stepping loop: a ray's crossings of the grid's column lines are t_c, t_c + t_dc,
    ... (accumulated in that order, as a stepping loop adds them) and likewise its row-line crossings; the cells
    it visits follow from the two merged in time order (a row crossing first on a tie, as the stepping loop
    does). So every ray's whole walk is a few array operations. A ray lying exactly on a grid line (0 * inf) steps
    rows with unknown times, as the stepping loop did. Returns at most max_steps steps.
    """
    rows, cols = grid.shape
    n = angles.shape[0]
    gx = x / cell_m
    gy = (rows * cell_m - y) / cell_m  # grid-down coordinate (row direction)
    c0, r0 = math.floor(gx), math.floor(gy)
    if not (0 <= r0 < rows and 0 <= c0 < cols):  # outside the grid: every ray is at the border at once
        return np.full((1, n), BORDER, dtype=np.int8), np.zeros((1, n)), np.full((1, n), 1.0 * cell_m)
    dx = np.cos(angles)
    dy = -np.sin(angles)  # row index grows southward
    with np.errstate(divide="ignore", invalid="ignore"):
        t_dc = np.where(dx != 0, np.abs(1.0 / dx), np.inf)
        t_dr = np.where(dy != 0, np.abs(1.0 / dy), np.inf)
        frac_c = gx - c0
        frac_r = gy - r0
        t_c = np.where(dx > 0, (1.0 - frac_c) * t_dc, frac_c * t_dc)
        t_r = np.where(dy > 0, (1.0 - frac_r) * t_dr, frac_r * t_dr)
        # crossings up to the one that takes the ray out (more do no harm: the ray has stopped by then)
        kc = max(cols - c0 if (dx > 0).any() else 0, c0 + 1 if (dx <= 0).any() else 0)
        kr = max(rows - r0 if (dy > 0).any() else 0, r0 + 1 if (dy <= 0).any() else 0)
        events = np.empty((n, kr + kc))
        events[:, 0], events[:, 1:kr] = t_r, t_dr[:, None]
        events[:, kr], events[:, kr + 1 :] = t_c, t_dc[:, None]
        events[:, :kr] = np.cumsum(events[:, :kr], axis=1)
        events[:, kr:] = np.cumsum(events[:, kr:], axis=1)
    lost_c, lost_r = np.isnan(t_c), np.isnan(t_r)
    lost = lost_c | lost_r
    if lost.any():  # on a grid line: the stepping loop's comparisons fail, so it steps rows only
        events[lost_c, kr:] = np.inf
        events[lost_r, :kr] = -np.inf
    order = np.argsort(events, axis=1, kind="stable")  # row crossings are first in each row: first on ties
    times = np.take_along_axis(events, order, axis=1)
    times[lost] = np.nan
    along_c = np.cumsum(order >= kr, axis=1)  # column steps taken after each crossing
    steps = min(max_steps, kr + kc)
    pad = steps + 1  # no walk leaves the padded grid
    wp = cols + 2 * pad
    padded = np.full((rows + 2 * pad, wp), BORDER, dtype=np.int8)
    padded[pad:-pad, pad:-pad] = grid
    # flat index in the padded grid after k crossings: start + (column steps) * step_c + (row steps) * step_r
    step_c = np.where(dx > 0, 1, -1)
    step_r = np.where(dy > 0, wp, -wp)
    at = np.zeros((n, steps), dtype=np.intp)
    at[:, 1:] = along_c[:, : steps - 1]
    at = (r0 + pad) * wp + c0 + pad + at * (step_c - step_r)[:, None] + np.arange(steps) * step_r[:, None]
    kinds = np.ascontiguousarray(np.take(padded, at).T)  # (steps, n)
    t_next = np.ascontiguousarray(times[:, :steps].T)
    t_in = np.empty_like(t_next)
    t_in[0] = 0.0
    t_in[1:] = t_next[:-1]
    out = kinds == BORDER
    t_out = np.where(out, t_in + 1.0, t_next)
    kinds[1:][np.cumsum(out, axis=0)[:-1] > 0] = FREE  # past the first border cell the ray has stopped
    return kinds, t_in * cell_m, t_out * cell_m


def _palette_bgr(bgr) -> np.ndarray:
    """A colour as the frame stores it (the painter worked in float32 and clipped to 0..255)."""
    return np.clip(np.asarray(bgr, dtype=np.float64).astype(np.float32), 0, 255).astype(np.uint8)


_BASE_PALETTE = np.array([BACKGROUND_BGR, FLOOR_BGR, WALL_BGR, GATE_BGR, BORDER_BGR], dtype=np.uint8)
_BACKGROUND, _FLOOR = 0, 1  # palette entries; a grid kind k paints entry k + 1, the i-th robot seen entry 5 + i
_KIND_TOP_M = np.array([0.0, WALL_HEIGHT_M, GATE_TOP_M, BORDER_HEIGHT_M])  # by kind (FREE never paints)
_KIND_BOTTOM_M = np.array([0.0, 0.0, GATE_CLEAR_M, 0.0])


def _tan_angle(height: np.ndarray, dist: np.ndarray, pitch: float, where: np.ndarray) -> np.ndarray:
    """tan(atan2(height, dist) - pitch) where `where` holds (0 elsewhere): the trigonometry only where it is used."""
    out = np.zeros(height.shape)
    np.arctan2(height, dist, out=out, where=where)
    np.subtract(out, pitch, out=out, where=where)
    np.tan(out, out=out, where=where)
    return out


def _paint_keys(lo: np.ndarray, hi: np.ndarray, key: np.ndarray, base: np.ndarray) -> np.ndarray:
    """Painter's algorithm on all columns at once, in the transposed (W, H) layout (rows contiguous per column).

    lo, hi: (L, W) first row and one past the last row each layer covers, layers far first; key: (L, W) the code
    each layer paints, larger for nearer layers (so "the nearest covering layer" is a maximum); base: (H,) the
    code of the bare background per row. Returns (W, H) codes.
    Row v is inside [lo, hi) iff (v - lo) mod 2^k < hi - lo (unsigned): one subtraction and one comparison.
    """
    dtype = key.dtype
    rows = np.arange(base.shape[0], dtype=lo.dtype)
    length = np.where(hi > lo, hi - lo, 0).astype(lo.dtype)
    work = np.subtract(rows, lo[:, :, None])  # (L, W, H)
    np.less(work, length[:, :, None], out=work)
    if work.dtype != dtype:
        work = work.astype(dtype)
    work *= key[:, :, None]
    shown = work.max(axis=0)
    np.maximum(shown, base, out=shown)
    return shown


def _scene(camera: CameraModel, grid: np.ndarray, cell: float, pose: tuple[float, ...], robots) -> tuple:
    """Palette codes of the noise-free frame, (H, W) uint8 (or uint16 with very many robots), and the palette."""
    x, y, z, yaw, pitch, _roll = pose
    W, H = camera.width, camera.height
    f = camera.focal_px
    bearings, cosb, row_atan = _camera_tables(camera)
    angles = yaw + bearings
    kinds, d_in, d_out = _cast_columns(grid, cell, x, y, angles, grid.shape[0] + grid.shape[1] + 4)

    # Keep the nearest _MAX_LAYERS non-free hits per column (fewer if no column has that many).
    hit = kinds != FREE
    n_layers = min(_MAX_LAYERS, int(hit.sum(axis=0).max()))
    pick = np.argsort(~hit, axis=0, kind="stable")[:n_layers] * W + np.arange(W)
    lay_kind = np.take(kinds, pick).astype(np.intp)
    valid = lay_kind != FREE
    near = np.where(valid, np.maximum(np.take(d_in, pick) * cosb, 1e-3), np.inf)
    far = np.maximum(np.take(d_out, pick) * cosb, 1e-3)
    z_bot = _KIND_BOTTOM_M[lay_kind]
    z_top = _KIND_TOP_M[lay_kind]
    paint = lay_kind + 1
    palette = [_BASE_PALETTE]

    # Robots: vertical cylinders, one layer each (one that no column sees paints nothing and is left out).
    rob = []
    if len(robots):
        ux, uy = np.cos(angles), np.sin(angles)
    for rx, ry, bgr in robots:
        ddx, ddy = float(rx) - x, float(ry) - y
        if ddx * ddx + ddy * ddy < 1e-4:
            continue
        t_mid = ddx * ux + ddy * uy
        perp2 = ddx * ddx + ddy * ddy - t_mid * t_mid
        seen = (perp2 < ROBOT_RADIUS_M ** 2) & (t_mid > 0)
        if not seen.any():
            continue
        t_hit = t_mid - np.sqrt(np.maximum(ROBOT_RADIUS_M ** 2 - perp2, 0.0))
        t_back = t_mid + np.sqrt(np.maximum(ROBOT_RADIUS_M ** 2 - perp2, 0.0))
        r_near = np.where(seen, t_hit * cosb, np.inf)
        r_valid = np.isfinite(r_near)
        rob.append((np.where(r_valid, np.maximum(r_near, 1e-3), np.inf), np.maximum(t_back * cosb, 1e-3), r_valid,
                    len(_BASE_PALETTE) + len(palette) - 1))
        palette.append(_palette_bgr(bgr)[None])
    if rob:
        near = np.concatenate([near, np.stack([r[0] for r in rob])])
        far = np.concatenate([far, np.stack([r[1] for r in rob])])
        valid = np.concatenate([valid, np.stack([r[2] for r in rob])])
        z_bot = np.concatenate([z_bot, np.zeros((len(rob), W))])
        z_top = np.concatenate([z_top, np.full((len(rob), W), ROBOT_HEIGHT_M)])
        paint = np.concatenate([paint, np.repeat(np.array([r[3] for r in rob], dtype=np.intp)[:, None], W, 1)])

    # Far first; equal depths keep the later layer on top (a stable sort).
    by_depth = np.argsort(-near, axis=0, kind="stable") * W + np.arange(W)
    near, far, valid = np.take(near, by_depth), np.take(far, by_depth), np.take(valid, by_depth)
    z_bot, z_top, paint = np.take(z_bot, by_depth), np.take(z_top, by_depth), np.take(paint, by_depth)
    # Each layer's rows in each column: top = the far top edge if the camera is above the top, else the near one.
    d_near = np.where(np.isfinite(near), near, 1.0)
    top = camera.cy + f * _tan_angle(z - z_top, np.where(z > z_top, far, d_near), pitch, valid)
    bot = camera.cy + f * _tan_angle(z - z_bot, d_near, pitch, valid)
    # Row v is covered iff top <= v <= bot, i.e. ceil(top) <= v < floor(bot) + 1 (NaN covers nothing).
    row_type = np.uint8 if H < 255 else np.uint16
    lo = np.fmax(np.fmin(np.ceil(top), H), 0).astype(row_type)
    hi = np.fmin(np.fmax(np.floor(bot) + 1.0, 0), H).astype(row_type)
    hi[~valid] = 0
    # Codes: the bare background is its palette entry; a layer at depth rank r paints (r + 1) * n_pal + entry.
    n_pal = len(_BASE_PALETTE) + len(palette) - 1
    n_codes = (near.shape[0] + 1) * n_pal
    if n_codes > 65535:
        raise ValueError(f"render: too many robots in view ({len(rob)})")
    code_type = np.uint8 if n_codes <= 256 else np.uint16
    key = ((np.arange(1, near.shape[0] + 1)[:, None] * n_pal) + paint).astype(code_type)
    horizon = ((pitch + row_atan) > 0)[:, 0]  # rows below the horizon see the floor
    base = np.where(horizon, _FLOOR, _BACKGROUND).astype(code_type)
    codes = cv2.transpose(_paint_keys(lo, hi, key, base))  # (H, W)
    # code -> B, G, R rows (at least the 256 entries cv2.LUT takes; codes past n_codes never occur)
    colours = np.concatenate(palette).T[:, np.arange(max(256, n_codes)) % n_pal]
    return codes, colours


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

    The scene is painted as palette codes and coloured once with look-up tables; only the floor's speckle and the
    sensor noise are float32 arithmetic (the same operations, in the same order, on the same random draws as a
    float32 painter would do).
    """
    if len(camera_pose) != 6:
        raise ValueError(f"render: camera_pose must be (x, y, z, yaw, pitch, roll), got {camera_pose!r}")
    pose = tuple(float(v) for v in camera_pose)
    if not all(math.isfinite(v) for v in pose):
        raise ValueError(f"render: camera_pose must be finite, got {camera_pose!r}")
    roll = pose[5]
    W, H = camera.width, camera.height
    codes, colours = _scene(camera, np.asarray(arena.grid), float(arena.cell_m), pose, robots)
    if codes.dtype == np.uint8:
        channels = [cv2.LUT(codes, colours[c]) for c in range(3)]
    else:
        channels = [colours[c][codes] for c in range(3)]
    if rng is not None:
        # Floor texture: low-contrast speckle so a real blob extractor has something to ignore.
        speckle = rng.standard_normal((H, W, 1), dtype=np.float32)[:, :, 0]
        speckle *= np.float32(4.0)
        floor = (codes == _FLOOR).view(np.uint8)
        for c in range(3):
            speckled = speckle + np.float32(FLOOR_BGR[c])
            np.clip(speckled, 0, 255, out=speckled)
            cv2.copyTo(speckled.astype(np.uint8), floor, channels[c])
    out = cv2.merge(channels)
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
        noisy = rng.standard_normal(out.shape, dtype=np.float32)
        noisy *= np.float32(noise_sigma)
        lit = out.astype(np.float32)
        lit *= np.float32(gain)
        noisy += lit
        noisy += np.float32(0.5)
        np.clip(noisy, 0, 255, out=noisy)
        out = noisy.astype(np.uint8)
    return out
