"""Scoring a map against the ground truth, as in the paper's Table 1, plus the blank-map baseline.

- accuracy: +1 for each cell where map and ground truth agree (both occupied or both free), −1 otherwise; a map
  cell is occupied when its recency is > 0; ground truth occupied = wall or gate;
- blank-map score: what an all-empty map would get (256 − 2·occupied on 16 × 16) — the baseline to read next to
  every accuracy;
- coverage: share of ground-truth clusters (8-connected occupied cells) with at least one cell occupied in the map;
- time to cover: the first time coverage reaches 100 %, tracked by the caller over time.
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
    return MapScore(
        accuracy_score=accuracy(occupied, truth),
        accuracy_max=int(truth.size),
        blank_map_score=accuracy(np.zeros_like(truth), truth),
        coverage=(found / total) if total else 1.0,
        clusters_found=found,
        clusters_total=total,
    )


def team_map(maps: list[np.ndarray]) -> np.ndarray:
    """The team map: the cell-wise maximum of the robots' recency grids."""
    if not maps:
        raise ValueError("no maps to combine")
    return np.maximum.reduce([np.asarray(m) for m in maps])
