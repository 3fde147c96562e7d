"""ROS map_server occupancy maps: a binary PGM (P5) and its YAML, for each robot's map, the team's and the truth.

One pixel per arena cell (`resolution` = the cell size in metres), the image's top row the north row, `origin` the
south-west corner (0, 0, 0): the map lines up with the world frame, so a ROS tool shows the maps where the robots
were. `mode: trinary`, `negate: 0`: map_server reads a pixel p as occupancy (255 - p) / 255 and calls it occupied
above `occupied_thresh` (0.65) and free below `free_thresh` (0.196).

The recency grid has no "unknown": a cell is a landmark (recency 1..255) or not. A landmark becomes a pixel from
88 (recency 1, occupancy 0.655, just occupied) down to 0 (recency 255): darker is more recent, and every landmark
loads as occupied. Any other cell is 254 (free). The truth uses 0 for walls and gates, 254 for the floor.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bridge.atomic_file import atomic_write

OCCUPIED_THRESH = 0.65
FREE_THRESH = 0.196
FREE_PIXEL = 254
# the brightest pixel map_server still reads as occupied: (255 - p) / 255 > 0.65  <=>  p < 89.25
LIGHTEST_OCCUPIED = 88


def recency_to_pixels(grid: np.ndarray) -> np.ndarray:
    """Recency 0..255 -> PGM pixels: 0 -> free (254); 1..255 -> 88..0, linearly."""
    g = np.asarray(grid, np.int32)
    occupied = LIGHTEST_OCCUPIED - (g - 1) * LIGHTEST_OCCUPIED // 254
    return np.where(g > 0, occupied, FREE_PIXEL).astype(np.uint8)


def pgm_bytes(pixels: np.ndarray) -> bytes:
    rows, cols = pixels.shape
    return f"P5\n{cols} {rows}\n255\n".encode() + np.ascontiguousarray(pixels, np.uint8).tobytes()


def yaml_text(image_name: str, resolution_m: float) -> str:
    return (f"image: {image_name}\n"
            f"mode: trinary\n"
            f"resolution: {resolution_m:.6f}\n"
            f"origin: [0.0, 0.0, 0.0]\n"
            f"negate: 0\n"
            f"occupied_thresh: {OCCUPIED_THRESH}\n"
            f"free_thresh: {FREE_THRESH}\n")


def write_map(out: Path, name: str, grid: np.ndarray, cell_m: float) -> tuple[Path, Path]:
    """map_<name>.pgm and map_<name>.yaml from a recency grid (or any grid where > 0 means occupied)."""
    out = Path(out)
    pgm, yml = out / f"map_{name}.pgm", out / f"map_{name}.yaml"
    atomic_write(pgm, pgm_bytes(recency_to_pixels(grid)))
    atomic_write(yml, yaml_text(pgm.name, cell_m).encode())
    return pgm, yml


def write_maps(out: Path, cell_m: float, robot_grids: dict[str, np.ndarray], team: np.ndarray,
               truth: np.ndarray) -> list[Path]:
    """Every robot's map, `map_team` (the merged map) and `map_truth` (walls and gates of the arena); a robot named
    team or truth gets `map_robot_<name>`."""
    written: list[Path] = []
    for name, grid in robot_grids.items():
        # a robot called "team" or "truth" (`maslam robot --name`) must not overwrite the merged map or the truth
        written += write_map(out, f"robot_{name}" if name in ("team", "truth") else name, grid, cell_m)
    written += write_map(out, "team", team, cell_m)
    written += write_map(out, "truth", np.asarray(truth, bool).astype(np.uint8) * 255, cell_m)
    return written
