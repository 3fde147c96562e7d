"""Scoring a map against the ground truth, as in the paper's Table 1, plus the blank-map baseline.

- accuracy: +1 for each cell where map and ground truth agree (both occupied or both free), −1 otherwise; a map
  cell is occupied when its recency is > 0; ground truth occupied = wall or gate;
- blank-map score: what an all-empty map would get (256 − 2·occupied on 16 × 16) — the baseline to read next to
  every accuracy;
- coverage: share of ground-truth clusters (8-connected occupied cells) with at least one cell occupied in the map;
- time to cover: the first time coverage reaches 100 %, tracked by the caller over time;
- where the map is wrong: every cell that costs accuracy is a false obstacle (mapped, free in truth) or a missed
  obstacle (truth occupied, not mapped); a false obstacle either touches a true obstacle (one of its 8 neighbours
  is occupied in truth: the obstacle mapped fat or shifted) or stands alone (a landmark from nowhere). Since
  accuracy = agreeing - disagreeing cells = cells - 2 x wrong, the split always adds up:
  false_touching + false_alone + missed = wrong = (cells - accuracy) / 2.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from world.arena import Arena, clusters_of


@dataclass(frozen=True)
class MapScore:
    accuracy_score: int
    accuracy_max: int
    blank_map_score: int
    coverage: float
    clusters_found: int
    clusters_total: int
    wrong_cells: int = 0
    false_obstacles: int = 0
    false_touching: int = 0  # false obstacles with a true obstacle among their 8 neighbours (fattening, shifts)
    false_alone: int = 0
    missed_obstacles: int = 0

    def as_dict(self) -> dict:
        return asdict(self)


def accuracy(map_occupied: np.ndarray, truth_occupied: np.ndarray) -> int:
    if map_occupied.shape != truth_occupied.shape:
        raise ValueError(f"map shape {map_occupied.shape} differs from ground truth shape {truth_occupied.shape}")
    agree = int(np.count_nonzero(map_occupied == truth_occupied))
    return agree - (map_occupied.size - agree)


def score_map(recency: np.ndarray, arena: Arena) -> MapScore:
    """Score a recency grid (or any array where > 0 means occupied) against the arena's ground truth."""
    occupied = np.asarray(recency) > 0
    truth = arena.occupied()
    clusters = clusters_of(truth)
    found = sum(1 for cells in clusters if any(occupied[r, c] for r, c in cells))
    total = len(clusters)
    split = wrong_cells(occupied, truth)
    return MapScore(
        accuracy_score=accuracy(occupied, truth),
        accuracy_max=int(truth.size),
        blank_map_score=accuracy(np.zeros_like(truth), truth),
        coverage=(found / total) if total else 1.0,
        clusters_found=found,
        clusters_total=total,
        wrong_cells=int(split["false"].sum() + split["missed"].sum()),
        false_obstacles=int(split["false"].sum()),
        false_touching=int(split["false_touching"].sum()),
        false_alone=int(split["false_alone"].sum()),
        missed_obstacles=int(split["missed"].sum()),
    )


def touching(truth_occupied: np.ndarray) -> np.ndarray:
    """Cells with a true obstacle among their 8 neighbours (the cell itself not counted)."""
    t = np.pad(np.asarray(truth_occupied, bool), 1)
    rows, cols = truth_occupied.shape
    near = np.zeros((rows, cols), bool)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            if dr or dc:
                near |= t[1 + dr:1 + dr + rows, 1 + dc:1 + dc + cols]
    return near


def wrong_cells(map_occupied: np.ndarray, truth_occupied: np.ndarray) -> dict[str, np.ndarray]:
    """Boolean masks of the wrong cells: "false" (= "false_touching" | "false_alone") and "missed"."""
    occ, truth = np.asarray(map_occupied, bool), np.asarray(truth_occupied, bool)
    if occ.shape != truth.shape:
        raise ValueError(f"map shape {occ.shape} differs from ground truth shape {truth.shape}")
    false = occ & ~truth
    near = touching(truth)
    return {"false": false, "false_touching": false & near, "false_alone": false & ~near, "missed": truth & ~occ}


def team_map(maps: list[np.ndarray]) -> np.ndarray:
    """The team map: the cell-wise maximum of the robots' recency grids."""
    if not maps:
        raise ValueError("no maps to combine")
    return np.maximum.reduce([np.asarray(m) for m in maps])
