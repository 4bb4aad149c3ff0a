"""Planar polygon geometry in the mission frame (metres): area, simplicity, containment, distance.

Pure numpy. A polygon is an (N, 2) array of vertices (x east, y north), N >= 3, not closed
(the last vertex is not a copy of the first).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["signed_distance_m", "signed_area_m2", "self_intersection", "contains", "distance_to_polygon_m",
           "bounding_domain"]


def signed_area_m2(poly: np.ndarray) -> float:
    """Shoelace area (positive for counter-clockwise vertices)."""
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _orient(a, b, c) -> float:
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


def _on_segment(a, b, p, eps: float) -> bool:
    return (min(a[0], b[0]) - eps <= p[0] <= max(a[0], b[0]) + eps
            and min(a[1], b[1]) - eps <= p[1] <= max(a[1], b[1]) + eps)


def _segments_intersect(a, b, c, d, eps: float) -> bool:
    o1, o2, o3, o4 = _orient(a, b, c), _orient(a, b, d), _orient(c, d, a), _orient(c, d, b)
    if ((o1 > eps and o2 < -eps) or (o1 < -eps and o2 > eps)) and \
       ((o3 > eps and o4 < -eps) or (o3 < -eps and o4 > eps)):
        return True
    return ((abs(o1) <= eps and _on_segment(a, b, c, 1e-9)) or (abs(o2) <= eps and _on_segment(a, b, d, 1e-9))
            or (abs(o3) <= eps and _on_segment(c, d, a, 1e-9)) or (abs(o4) <= eps and _on_segment(c, d, b, 1e-9)))


def self_intersection(poly: np.ndarray) -> tuple[int, int] | None:
    """The first pair (i, j) of non-adjacent edges that touch or cross (edge i runs from vertex
    i to vertex i+1), or None for a simple polygon. O(N²): fine for hand-written areas."""
    n = len(poly)
    scale = float(np.ptp(poly, axis=0).max()) or 1.0
    eps = 1e-12 * scale * scale
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        for j in range(i + 1, n):
            if j == i or (j + 1) % n == i or (i + 1) % n == j:
                continue  # adjacent edges share a vertex by construction
            if _segments_intersect(a, b, poly[j], poly[(j + 1) % n], eps):
                return i, j
    return None


def contains(poly: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Even-odd point-in-polygon test for points (K, 2); boundary points count as inside only
    up to floating-point luck, so use :func:`distance_to_polygon_m` for margins."""
    pts = np.atleast_2d(np.asarray(pts, dtype=float))
    x, y = pts[:, 0:1], pts[:, 1:2]
    x0, y0 = poly[:, 0], poly[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    crosses = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xi = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    return np.count_nonzero(crosses & (x < xi), axis=1) % 2 == 1


def _distance_to_edges_m(poly: np.ndarray, pts: np.ndarray) -> np.ndarray:
    a = poly[None, :, :]
    b = np.roll(poly, -1, axis=0)[None, :, :]
    p = pts[:, None, :]
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, axis=2) / np.maximum(np.sum(ab * ab, axis=2), 1e-300), 0.0, 1.0)
    closest = a + t[..., None] * ab
    return np.sqrt(np.min(np.sum((p - closest) ** 2, axis=2), axis=1))


def distance_to_polygon_m(poly: np.ndarray, pts) -> np.ndarray:
    """Signed distance of points (K, 2) to the polygon boundary: negative inside, positive outside."""
    pts = np.atleast_2d(np.asarray(pts, dtype=float))
    d = _distance_to_edges_m(poly, pts)
    return np.where(contains(poly, pts), -d, d)


def bounding_domain(poly: np.ndarray) -> tuple[float, float, float, float]:
    """(xmin, xmax, ymin, ymax) of the vertices."""
    return (float(poly[:, 0].min()), float(poly[:, 0].max()),
            float(poly[:, 1].min()), float(poly[:, 1].max()))


def signed_distance_m(poly: np.ndarray, xy) -> float:
    """Distance of a point to the polygon's boundary: negative inside, positive outside (m).

    Plain Python over the edges (the physics loop calls it a few times per vehicle and tick;
    numpy's per-call overhead dominates for a handful of vertices); agrees with
    :func:`distance_to_polygon_m` (the fence code of sim_vehicle and onboard both use it)."""
    px, py = float(xy[0]), float(xy[1])
    pts = poly.tolist() if isinstance(poly, np.ndarray) else poly
    n = len(pts)
    best = math.inf
    inside = False
    for i in range(n):
        ax, ay = pts[i]
        bx, by = pts[(i + 1) % n]
        if (ay > py) != (by > py) and px < ax + (py - ay) * (bx - ax) / (by - ay):
            inside = not inside
        dx, dy = bx - ax, by - ay
        ll = dx * dx + dy * dy
        t = 0.0 if ll <= 0 else min(max(((px - ax) * dx + (py - ay) * dy) / ll, 0.0), 1.0)
        ex, ey = ax + t * dx - px, ay + t * dy - py
        best = min(best, ex * ex + ey * ey)
    d = math.sqrt(best)
    return -d if inside else d
