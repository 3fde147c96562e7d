"""Camera frame -> polar detections of walls, gates and robots, plus the bearings that are seen empty.

Pipeline (all on the 8-bit frame, integer only after the start-up tables):
1. OpenCV colour segmentation: BGR -> HSV, one `inRange` mask per class (wall dark, gate light yellow with
   S 90..222, robot saturated and not gate-coloured, so a fully saturated yellow robot is a robot; border
   near-white unsaturated), 3x3 opening against sensor noise.
2. OpenCV blob extraction (`connectedComponentsWithStats`); blobs smaller than `min_blob_px` are noise.
3. Column scan: for each column and class, the lowest pixel = the ground contact (for a gate: the lintel's
   bottom edge, whose height is known). Columns are grouped into bands (`band_px` wide, 16 bands on 176 px) so a
   wide wall gives one detection per band, i.e. roughly one per map cell it covers.
4. Vision-to-polar through integer lookup tables built from the `CameraModel` at start-up:
   row -> forward distance (mm) per contact height, column -> bearing (bau) and 1/cos(bearing) (Q14).
   range = forward * sec >> 14.
5. Certainty 1..255 = edge sharpness (blur spreads the contact edge over rows) x band completeness x a range
   falloff x truncation (contact below the image) x stepping (accelerometer hint).

Free rays: bands with no wall/gate contact out to `max_range_mm` (2000 mm by default): the map decrements
landmarks their ray crosses. A band blocked by a robot or the border gives a free ray that ends there (less a
margin). The border is never a landmark; its contacts go to `border_rays` so the filter can use the known arena
outline.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from phone_app import budget
from phone_app.faces import Face, FaceParams, find_faces
from phone_app.fixedpoint import Q14, bau_from_rad
from phone_app.ranges import LONG_VISION_RANGE_MM

INFINITE_MM = 1 << 30
DEFAULT_MAX_RANGE_MM = LONG_VISION_RANGE_MM  # the default method's "long-vision"; the paper: MAX_SENSOR_RANGE_MM


@dataclass(frozen=True)
class Detection:
    range_mm: int
    bearing_bau: int  # signed, left positive, relative to the camera axis
    cls: str  # "wall" | "gate" | "robot"
    certainty: int  # 1..255
    hue: int = -1  # robots: OpenCV hue 0..179 of the blob (tells robots apart); -1 otherwise


@dataclass
class VisionResult:
    detections: list[Detection] = field(default_factory=list)
    free_rays: list[tuple[int, int]] = field(default_factory=list)  # (bearing_bau, range_mm)
    cycles: int = 0
    border_rays: list[tuple[int, int, int]] = field(default_factory=list)  # (bearing_bau, range_mm, certainty)
    max_range_mm: int = DEFAULT_MAX_RANGE_MM
    faces: list[Face] = field(default_factory=list)  # straight wall/gate/border faces (phone_app.faces)

    def landmarks(self) -> list[Detection]:
        return [d for d in self.detections if d.cls in ("wall", "gate")]


@dataclass(frozen=True)
class VisionParams:
    max_range_mm: int = DEFAULT_MAX_RANGE_MM
    band_px: int = 11
    min_band_cols: int = 3
    edge_px: int = 2
    min_blob_px: int = 8
    min_robot_px: int = 20
    wall_v_max: int = 72
    gate_h_lo: int = 14
    gate_h_hi: int = 40
    gate_s_min: int = 90
    gate_s_max: int = 222
    gate_v_min: int = 110
    robot_s_min: int = 110
    robot_v_min: int = 60
    border_s_max: int = 45
    border_v_min: int = 172
    free_margin_permille: int = 80  # free rays end this share short of a robot/border contact
    stepping_certainty_q8: int = 160
    # The height under a gate's lintel, as the team measured it on the arena: a gate's bottom edge in the image is
    # this high, so its range comes from a second row-to-range table.
    gate_clear_mm: int = 150
    # Report wall/gate contacts on the image's bottom row as detections (their range is only an upper bound).
    # Off in both methods: a measured range the paper's polar model needs does not exist there (docs/perception.md).
    bottom_contacts: bool = False
    faces: FaceParams | None = field(default_factory=FaceParams)  # None: no face fitting


class Vision:
    """Built once from the camera calibration; `process` is the per-frame hot path."""

    def __init__(self, calib, params: VisionParams | None = None) -> None:
        self.calib = calib
        self.params = params or VisionParams()
        p = self.params
        if calib.width % p.band_px:
            raise ValueError(f"Vision: band_px {p.band_px} must divide the frame width {calib.width}")
        self.width, self.height = int(calib.width), int(calib.height)
        clear = p.gate_clear_mm / 1000.0
        # Start-up tables (floats allowed here, never in process()).
        fwd_ground = calib.ground_forward_of_row(np.arange(self.height), 0.0)
        fwd_gate = calib.ground_forward_of_row(np.arange(self.height), clear)
        self.row_forward_mm = {"ground": self._mm_table(fwd_ground), "gate": self._mm_table(fwd_gate)}
        bearings = calib.column_bearings()
        self.col_bearing_bau = np.array([bau_from_rad(b) for b in bearings], dtype=np.int64)
        self.col_bearing_bau = ((self.col_bearing_bau + 32768) & 0xFFFF) - 32768
        self.col_sec_q14 = np.round(Q14 / np.cos(bearings)).astype(np.int64)
        self.col_tan_q14 = np.round(Q14 * np.tan(bearings)).astype(np.int64)
        self.n_bands = self.width // p.band_px
        self.band_centre_col = np.arange(self.n_bands) * p.band_px + p.band_px // 2
        # Rows that can hold a contact within max range (scan cost and validity).
        self.first_row = int(np.argmax(self.row_forward_mm["ground"] <= p.max_range_mm * 2))
        self._kernel = np.ones((3, 3), np.uint8)
        # row + 1 per pixel (0 = no row): the lowest set row of a 0/255 mask is a column maximum of mask & code
        self._row_code = np.repeat(np.arange(1, self.height + 1)[:, None], self.width, axis=1).astype(
            np.uint8 if self.height < 255 else np.int64)
        # each column's distance to its band's centre: the contact column chosen is the nearest (the leftmost of
        # equals)
        self._centre_dist = np.abs(np.arange(self.width) - np.repeat(self.band_centre_col, p.band_px))
        self.cost = budget.DEFAULT_COST

    @staticmethod
    def _mm_table(forward_m: np.ndarray) -> np.ndarray:
        out = np.where(np.isfinite(forward_m), np.round(forward_m * 1000.0), INFINITE_MM)
        return np.minimum(out, INFINITE_MM).astype(np.int64)

    def _check(self, frame) -> None:
        if not isinstance(frame, np.ndarray):
            raise ValueError(f"Vision.process: frame must be a numpy array, got {type(frame).__name__}")
        if frame.dtype != np.uint8 or frame.shape != (self.height, self.width, 3):
            raise ValueError(f"Vision.process: frame must be uint8 {(self.height, self.width, 3)} BGR, "
                             f"got {frame.dtype} {frame.shape}")

    def masks(self, frame: np.ndarray) -> dict[str, np.ndarray]:
        """Per-class uint8 masks (0/255) after segmentation, opening and the blob-size filter.

        Cost: an empty mask skips the opening and the labelling; blob areas come from a label count (the labels
        without OpenCV's per-blob statistics, which cost three times the labelling), and only the kept robot
        blobs get a bounding box.
        """
        p = self.params
        hsv = cv2.cvtColor(frame, cv2.COLOR_BGR2HSV)
        wall = cv2.inRange(hsv, (0, 0, 0), (179, 255, p.wall_v_max))
        gate = cv2.inRange(hsv, (p.gate_h_lo, p.gate_s_min, p.gate_v_min), (p.gate_h_hi, p.gate_s_max, 255))
        sat = cv2.inRange(hsv, (0, p.robot_s_min, p.robot_v_min), (179, 255, 255))
        # a fully saturated yellow/orange robot is a robot, not a gate (gate cardboard is paler: S ~170)
        robot = cv2.bitwise_and(sat, cv2.bitwise_not(gate))
        border = cv2.inRange(hsv, (0, 0, p.border_v_min), (179, p.border_s_max, 255))
        out = {"robot_stats": np.zeros((0, 5), dtype=np.int32)}
        for name, m, min_px in (("wall", wall, p.min_blob_px), ("gate", gate, p.min_blob_px),
                                ("robot", robot, p.min_robot_px), ("border", border, p.min_blob_px)):
            if cv2.countNonZero(m):
                m = cv2.morphologyEx(m, cv2.MORPH_OPEN, self._kernel)
            if name != "border" and cv2.countNonZero(m):
                n, labels = cv2.connectedComponents(m, connectivity=8)
                area = np.bincount(labels.ravel(), minlength=n)
                keep = area >= min_px
                keep[0] = False
                if not keep[1:].all():  # drop the small blobs (else the mask is its blobs already)
                    paint = np.where(keep, 255, 0).astype(np.uint8)
                    m = cv2.LUT(labels.astype(np.uint8), np.resize(paint, 256)) if n <= 256 else paint[labels]
                if name == "robot":
                    out["robot_stats"] = self._blob_stats(labels, area, keep)
            out[name] = m
        out["value"] = hsv[:, :, 2]
        out["hue"] = hsv[:, :, 0]
        return out

    @staticmethod
    def _blob_stats(labels: np.ndarray, area: np.ndarray, keep: np.ndarray) -> np.ndarray:
        """(x, y, width, height, area) per kept blob, in label order, as OpenCV's blob statistics give them."""
        stats = np.zeros((int(np.count_nonzero(keep)), 5), dtype=np.int32)
        for k, label in enumerate(np.nonzero(keep)[0].tolist()):
            x, y, w, h = cv2.boundingRect((labels == label).view(np.uint8))
            stats[k] = (x, y, w, h, area[label])
        return stats

    def _bottoms(self, mask: np.ndarray) -> np.ndarray:
        """Lowest set row per column, -1 where the column is empty (a mask of 0/255)."""
        if self._row_code.dtype == np.uint8:  # 255 & (row + 1) = row + 1: the lowest row is the largest code
            low = cv2.bitwise_and(mask, self._row_code).max(axis=0)
        else:
            low = np.where(mask > 0, self._row_code, 0).max(axis=0)
        return low.astype(np.int64) - 1

    def _forward(self, rows: np.ndarray, table: str) -> np.ndarray:
        t = self.row_forward_mm[table]
        return np.where(rows >= 0, t[np.maximum(rows, 0)], INFINITE_MM)

    def _sharpness_q8(self, value: np.ndarray, row: int, col: int) -> int:
        """How crisp the contact edge is: max one-row step over the full contrast (256 = crisp)."""
        lo, hi = max(0, row - 3), min(self.height - 1, row + 4)
        colv = value[lo : hi + 1, col].tolist()  # at most 8 values: Python ints beat numpy calls here
        if len(colv) < 3:
            return 128
        step = max(abs(b - a) for a, b in zip(colv[:-1], colv[1:], strict=True))
        contrast = abs(colv[-2] + colv[-1] - colv[0] - colv[1]) >> 1
        return min(256, step * 256 // max(contrast, 24))

    def process(self, frame: np.ndarray, stepping: bool = False) -> VisionResult:
        """Detections and free rays for one frame. stepping: the accelerometer says the robot is walking."""
        self._check(frame)
        p = self.params
        m = self.masks(frame)
        value = m["value"]
        classes = ("wall", "gate", "robot", "border")
        bottoms = {k: self._bottoms(m[k]) for k in classes}
        sec = self.col_sec_q14
        forward = {k: self._forward(bottoms[k], "gate" if k == "gate" else "ground") for k in classes}
        ranges = {k: (forward[k] * sec) >> 14 for k in classes}
        in_range = {k: (bottoms[k] >= 0) & (r <= p.max_range_mm) for k, r in ranges.items()}
        # A contact is real only if floor shows just below it: a wall whose foot hides behind a gate's lintel or
        # a robot would otherwise give a range that is too short. (Below a gate's lintel anything may show.)
        cols_idx = np.arange(self.width)
        for cls, others in (("wall", ("gate", "robot", "border")), ("border", ("wall", "gate", "robot"))):
            blockers = cv2.bitwise_or(cv2.bitwise_or(m[others[0]], m[others[1]]), m[others[2]])
            below = np.zeros(self.width, dtype=bool)
            for k in (1, 2):
                below |= blockers[np.minimum(bottoms[cls] + k, self.height - 1), cols_idx] > 0
            in_range[cls] &= ~below | (bottoms[cls] >= self.height - 2)
        result = VisionResult(max_range_mm=p.max_range_mm)
        nb, bw = self.n_bands, p.band_px
        far = self.width  # larger than any column's distance to its band's centre
        bearing = self.col_bearing_bau.tolist()
        landmark_band = np.zeros(nb, dtype=bool)
        for cls in ("wall", "gate"):
            present = in_range[cls]
            count = present.reshape(nb, bw).sum(axis=1)
            landmark_band |= count > 0  # an obstacle in the band, measured or not: no free ray through it
            # A contact on the image's bottom row is the obstacle running out of the picture: its foot is nearer
            # than the nearest floor the camera sees (0.36 m), by up to that much, so the row's range is only an
            # upper bound. As a point it lands a cell or more beyond the face (behind a one-cell wall, or in the
            # free cell beside a corner), and clearing up to it erases the true face: such columns give no
            # detection (`bottom_contacts` keeps them, at a quarter of the certainty).
            if not p.bottom_contacts:
                present = present & (bottoms[cls] < self.height - 1)
                count = present.reshape(nb, bw).sum(axis=1)
            # contact columns at least `edge_px` inside the blob's run: its lateral edges are the obstacle's
            # corners, where a small error lands the point in the neighbouring cell
            core = present.copy()
            for k in range(1, p.edge_px + 1):
                core[k:] &= present[:-k]
                core[:-k] &= present[k:]
            core_b = core.reshape(nb, bw)
            bands = np.nonzero((count >= p.min_band_cols) & core_b.any(axis=1))[0]
            if not bands.size:
                continue
            pick = (np.where(core, self._centre_dist, far).reshape(nb, bw).argmin(axis=1)
                    + np.arange(nb) * bw).tolist()
            rows, rngs, counts = bottoms[cls].tolist(), ranges[cls].tolist(), count.tolist()
            for b in bands.tolist():
                col = pick[b]
                cert = self._certainty(value, rows[col], col, counts[b], rngs[col], stepping)
                result.detections.append(Detection(rngs[col], bearing[col], cls, cert))
        # Nearest non-landmark blocker per band (robot or border) shortens that band's free ray.
        robot_near = np.where(in_range["robot"], ranges["robot"], INFINITE_MM).reshape(nb, bw).min(axis=1)
        border_near = np.where(in_range["border"], ranges["border"], INFINITE_MM).reshape(nb, bw).min(axis=1)
        blocked_mm = np.minimum(np.minimum(np.full(nb, p.max_range_mm, dtype=np.int64), robot_near), border_near)
        border_count = in_range["border"].reshape(nb, bw).sum(axis=1).tolist()
        border_pick = (np.where(in_range["border"], self._centre_dist, far).reshape(nb, bw).argmin(axis=1)
                       + np.arange(nb) * bw).tolist()
        border_rows, border_rngs = bottoms["border"].tolist(), ranges["border"].tolist()
        robot_near = robot_near.tolist()
        landmark_band, blocked_mm = landmark_band.tolist(), blocked_mm.tolist()
        for b in range(nb):
            if not landmark_band[b]:
                length = blocked_mm[b]
                if length < p.max_range_mm:
                    length -= length * p.free_margin_permille // 1000
                result.free_rays.append((bearing[int(self.band_centre_col[b])], length))
            if border_count[b] >= p.min_band_cols:
                col = border_pick[b]
                rng_mm = border_rngs[col]
                if rng_mm <= robot_near[b]:
                    cert = self._certainty(value, border_rows[col], col, border_count[b], rng_mm, stepping)
                    result.border_rays.append((bearing[col], rng_mm, cert))
        face_points = 0
        if p.faces is not None:
            for cls in ("wall", "gate", "border"):
                fwd = np.where(in_range[cls], forward[cls], 0)
                fwd = np.where(bottoms[cls] >= self.height - 1, 0, fwd)  # a contact below the image is no point
                face_points += int(np.count_nonzero(fwd))
                result.faces.extend(find_faces(fwd, self.col_tan_q14, p.faces))
        for x0, y0, w, h, _area in m["robot_stats"]:
            row = int(y0 + h - 1)
            col = int(x0 + w // 2)
            fwd = int(self.row_forward_mm["ground"][row])
            if fwd >= INFINITE_MM:
                continue
            rng_mm = (fwd * int(sec[col])) >> 14
            cert = self._certainty(value, row, col, bw, rng_mm, stepping)
            hue = int(m["hue"][int(y0 + h // 2), col])
            result.detections.append(Detection(rng_mm, int(self.col_bearing_bau[col]), "robot", cert, hue))
        rows_scanned = self.width * (self.height - self.first_row) * 4
        result.cycles = self.cost.vision(self.width * self.height, 4, 3, rows_scanned, len(result.detections)
                                         + len(result.border_rays))
        result.cycles += self.cost.faces(face_points, len(result.faces))
        return result

    def _certainty(self, value: np.ndarray, row: int, col: int, cols_present: int, rng_mm: int,
                   stepping: bool) -> int:
        p = self.params
        c = 255 * self._sharpness_q8(value, row, col) >> 8
        c = c * min(256, cols_present * 256 // p.band_px) >> 8
        c = c * (256 - rng_mm * 96 // max(1, p.max_range_mm)) >> 8
        if row >= self.height - 1:
            c = c >> 2  # contact below the image: the range is only an upper bound
        if stepping:
            c = c * p.stepping_certainty_q8 >> 8
        return max(1, min(255, c))


def classify_motion(samples_digits, still_var: int = 9, fallen_z_max: int = 28) -> str:
    """'standing' | 'stepping' | 'fallen' from recent LIS302DL samples (int8 digits, 18 mg each, shape (n, 3)).

    Upright, gravity is on the body's z axis (~56 digits); lying, it is not (|z| below ~0.5 g). Stepping shakes
    the magnitude: its variance over the window (integer digits^2) exceeds `still_var` (~0.05 g sd).
    """
    a = np.asarray(samples_digits, dtype=np.int64)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < 2:
        raise ValueError(f"classify_motion: need samples of shape (n>=2, 3), got {a.shape}")
    z = a[:, 2]
    if int(np.abs(z).sum()) < fallen_z_max * a.shape[0]:
        return "fallen"
    n = a.shape[0]
    # variance of z (a proxy for magnitude while upright), integer: (n*sum(z^2) - sum(z)^2) / n^2
    var = (n * int((z * z).sum()) - int(z.sum()) ** 2) // (n * n)
    return "stepping" if var > still_var else "standing"
