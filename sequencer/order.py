"""The order of the postures: a short tour in slider space from home, through every posture.

The cost of a move is the time of a velocity- and acceleration-limited move of the slider that
travels farthest (the slowest slider sets the time), a function of the largest slider
displacement. The tour is built by nearest neighbour (a k-d tree in the max-norm) and improved by
2-opt restricted to each posture's nearest neighbours, with a work queue ("don't look bits"), so
that both take about N log N for well-spread postures. Deterministic.

Not modelled: the curvature of the actual paths (interpolated in the device's coordinates, not in
slider space), settling times (the same at every posture, so they do not change the best order).
"""

from __future__ import annotations

import collections
import math

import numpy as np
from scipy.spatial import cKDTree


def move_time(distance: np.ndarray | float, speed: float, accel: float) -> np.ndarray:
    """Duration (s) of a rest-to-rest trapezoidal move over `distance` (m)."""
    d = np.abs(np.asarray(distance, dtype=float))
    full = d >= speed * speed / accel
    with np.errstate(invalid="ignore"):
        return np.where(full, d / speed + speed / accel, 2.0 * np.sqrt(d / accel))


def tour_cost(points: np.ndarray, speed: float, accel: float) -> float:
    """Sum of move times along consecutive rows of points (K, 6)."""
    if len(points) < 2:
        return 0.0
    d = np.max(np.abs(np.diff(points, axis=0)), axis=1)
    return float(np.sum(move_time(d, speed, accel)))


def _nearest_neighbour(x: np.ndarray, tree: cKDTree) -> list[int]:
    n = len(x)
    visited = np.zeros(n, dtype=bool)
    visited[0] = True
    tour = [0]
    cur = 0
    remaining = np.arange(1, n)
    for _ in range(n - 1):
        nxt = -1
        k = 8
        while k <= 128 and k < 4 * n:
            _, idx = tree.query(x[cur], k=min(k, n), p=np.inf)
            free = idx[~visited[idx]]
            if len(free):
                nxt = int(free[0])
                break
            k *= 4
        if nxt < 0:
            remaining = remaining[~visited[remaining]]
            dist = np.max(np.abs(x[remaining] - x[cur]), axis=1)
            nxt = int(remaining[int(np.argmin(dist))])
        visited[nxt] = True
        tour.append(nxt)
        cur = nxt
    return tour


def _two_opt(
    x: np.ndarray, tour: list[int], tree: cKDTree, speed: float, accel: float, k: int
) -> np.ndarray:
    n = len(tour)
    t = np.array(tour)
    pos = np.empty(n, dtype=int)
    pos[t] = np.arange(n)
    pts = x.tolist()
    knn = min(k + 1, n)
    nbrs = tree.query(x, k=knn, p=np.inf)[1][:, 1:].tolist()
    full = speed * speed / accel

    def cost(i: int, j: int) -> float:
        a, b = pts[i], pts[j]
        d = max(abs(a[0] - b[0]), abs(a[1] - b[1]), abs(a[2] - b[2]))
        d = max(d, abs(a[3] - b[3]), abs(a[4] - b[4]), abs(a[5] - b[5]))
        return d / speed + speed / accel if d >= full else 2.0 * math.sqrt(d / accel)

    def reverse(i: int, j: int) -> None:
        """Reverse the cyclic segment from position i to position j (inclusive)."""
        length = (j - i) % n + 1
        if 2 * length > n:  # the complement is shorter and reversing it is the same tour
            i, j, length = (j + 1) % n, (i - 1) % n, n - length
        idx = (i + np.arange(length)) % n
        seg = t[idx][::-1]
        t[idx] = seg
        pos[seg] = idx

    queue = collections.deque(range(n))
    queued = np.ones(n, dtype=bool)
    budget = 50 * n
    while queue and budget > 0:
        budget -= 1
        a = queue.popleft()
        queued[a] = False
        moved = None
        for step in (1, -1):
            b = int(t[(pos[a] + step) % n])
            d_ab = cost(a, b)
            for c in nbrs[a]:
                d_ac = cost(a, c)
                if d_ac >= d_ab:
                    break
                d = int(t[(pos[c] + step) % n])
                if c == b or d == a:
                    continue
                gain = d_ab + cost(c, d) - d_ac - cost(b, d)
                if gain > 1e-12:
                    if step == 1:
                        reverse(int(pos[b]), int(pos[c]))
                    else:
                        reverse(int(pos[c]), int(pos[b]))
                    moved = (a, b, c, d)
                    break
            if moved:
                break
        if moved:
            for v in moved:
                if not queued[v]:
                    queued[v] = True
                    queue.append(v)
    start = int(pos[0])
    return np.roll(t, -start)


def shortest_order(
    points: np.ndarray,
    home: np.ndarray,
    speed: float,
    accel: float,
    *,
    closed: bool = True,
    neighbours: int = 8,
) -> np.ndarray:
    """A short visiting order (indices into points (N, 6), slider positions) from `home` (6,).

    closed: the tour returns home at the end (otherwise the longer of the two moves touching home
    is left out, and the tour runs the other way round).
    """
    n = len(points)
    if n <= 1:
        return np.arange(n)
    x = np.vstack([np.asarray(home, dtype=float)[None], points])
    tree = cKDTree(x)
    tour = _two_opt(x, _nearest_neighbour(x, tree), tree, speed, accel, neighbours)
    if not closed:
        first = np.max(np.abs(x[tour[1]] - x[0]))
        last = np.max(np.abs(x[tour[-1]] - x[0]))
        if first > last:
            tour = np.concatenate([[0], tour[1:][::-1]])
    return tour[1:] - 1
