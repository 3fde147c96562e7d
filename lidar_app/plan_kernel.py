"""The frontier robot's path planner compiled (numba): 8-connected Dijkstra over a small boolean grid.

Why: in pure Python one plan of a 16 x 16 map costs about 3 ms and the robot replans every 0.5 s, a third of a
LiDAR mission's time once the line extraction was compiled. The steps are those `lidar_app.explore.plan`
documents; the heap holds (cost, row, col) tuples, all distinct (a cell is pushed again only with a strictly
lower cost), so they leave it in one order whatever the heap's layout, and the result is Python's `heapq`
version's exactly.
"""

from __future__ import annotations

import heapq
import math

import numpy as np
from numba import njit


@njit(cache=True)
def dijkstra(passable, r0, c0):
    rows, cols = passable.shape
    dist = np.full((rows, cols), np.inf)
    parent = np.full((rows, cols), -1, dtype=np.int64)
    dist[r0, c0] = 0.0
    drs = (-1, 1, 0, 0, -1, -1, 1, 1)
    dcs = (0, 0, -1, 1, -1, 1, -1, 1)
    diag = math.sqrt(2.0)
    heap = [(0.0, r0, c0)]
    while len(heap) > 0:
        d, r, c = heapq.heappop(heap)
        if d > dist[r, c]:
            continue
        for k in range(8):
            dr, dc = drs[k], dcs[k]
            w = 1.0 if k < 4 else diag
            rr, cc = r + dr, c + dc
            if not (0 <= rr < rows and 0 <= cc < cols) or not passable[rr, cc]:
                continue
            if dr != 0 and dc != 0 and not (passable[r + dr, c] and passable[r, c + dc]):
                continue
            nd = d + w
            if nd < dist[rr, cc]:
                dist[rr, cc] = nd
                parent[rr, cc] = r * cols + c
                heapq.heappush(heap, (nd, rr, cc))
    return dist, parent
