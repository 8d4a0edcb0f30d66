"""Exact closest points on a triangle mesh for many points at once, as
`trimesh.proximity.closest_point` gives them (closest points, distances, triangle ids), from a
KD-tree over the triangles' centroids and a numba kernel.

trimesh answers each point from an rtree in Python: 20,484 points on a 284k-face surface took
10.8 s, and a first query on a 40k-face skin 0.2 s to build its tree. Here each point's
candidates are the triangles of its K nearest centroids. No other triangle can be nearer when
the best distance found is at most (the K-th centroid distance - the largest centroid-to-corner
radius), since a triangle lies inside the ball of that radius about its centroid; a point that
fails the test is answered from every triangle whose centroid lies within (best + radius), so
the answer is always the exact minimum over the mesh. The point on a triangle is the Voronoi-
region test of Ericson, Real-Time Collision Detection (2005), section 5.1.5.
"""

from __future__ import annotations

import weakref

import numba
import numpy as np
import trimesh
from scipy.spatial import cKDTree

NEAREST = (8, 48)  # centroids a point tries, in turn, before the ball around it

_CACHE: "weakref.WeakKeyDictionary[trimesh.Trimesh, tuple]" = weakref.WeakKeyDictionary()


class _Index:
    """The triangles cut into pieces no larger than 1.5 times the median (a decimated skin has a
    few flat triangles 40 mm across among 1.6 mm ones, and one large radius would make every
    point's ball hold thousands of candidates); a piece's nearest point is its triangle's."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        corners = np.asarray(vertices, np.float64)[np.asarray(faces, np.int64)]
        parent = np.arange(len(corners), dtype=np.int64)
        cut = 1.5 * float(np.median(_radii(corners)))
        big = _radii(corners) > cut
        while big.any():
            a, b, c = (corners[big, i] for i in range(3))
            ab, bc, ca = (a + b) / 2, (b + c) / 2, (c + a) / 2
            parts = np.concatenate([np.stack(t, axis=1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
            corners = np.concatenate([corners[~big], parts])
            parent = np.concatenate([parent[~big], np.tile(parent[big], 4)])
            big = _radii(corners) > cut
        self.corners = np.ascontiguousarray(corners)
        self.parent = parent
        self.radius = float(_radii(corners).max())
        self.tree = cKDTree(corners.mean(axis=1))


def _radii(corners: np.ndarray) -> np.ndarray:
    return np.linalg.norm(corners - corners.mean(axis=1, keepdims=True), axis=2).max(axis=1)


def _index(mesh: trimesh.Trimesh) -> _Index:
    key = hash(mesh)  # trimesh's hash changes when vertices or faces change
    hit = _CACHE.get(mesh)
    if hit is not None and hit[0] == key:
        return hit[1]
    ix = _Index(mesh.vertices, mesh.faces)
    _CACHE[mesh] = (key, ix)
    return ix


def closest_point(mesh: trimesh.Trimesh, points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(closest (n, 3) mm, distance (n,) mm, triangle (n,) int) of each point on the mesh's
    triangles; the same call and answer as trimesh.proximity.closest_point."""
    p = np.ascontiguousarray(np.asarray(points, np.float64).reshape(-1, 3))
    if len(mesh.faces) == 0:
        raise ValueError("closest point on a mesh with no triangles: give a mesh with faces")
    ix = _index(mesh)
    n = len(p)
    out_p, out_d, out_t = np.empty((n, 3)), np.empty(n), np.empty(n, np.int64)
    if n == 0:
        return out_p, out_d, out_t
    todo = np.arange(n)
    for k in NEAREST:  # most points settle at the first k; those that do not try more centroids
        k = min(k, len(ix.corners))
        q = np.ascontiguousarray(p[todo])
        dk, cand = ix.tree.query(q, k=k)
        cand = np.ascontiguousarray(np.asarray(cand, np.int64).reshape(len(todo), k))
        _settle(q, ix, np.arange(0, len(todo) * k + 1, k, dtype=np.int64), cand.ravel(), todo, out_p, out_d, out_t)
        if k == len(ix.corners):
            return out_p, out_d, out_t
        todo = todo[out_d[todo] > np.asarray(dk).reshape(len(todo), k)[:, -1] - ix.radius]
        if len(todo) == 0:
            return out_p, out_d, out_t
    lists = ix.tree.query_ball_point(p[todo], out_d[todo] + ix.radius)
    starts = np.zeros(len(todo) + 1, np.int64)
    np.cumsum([len(c) for c in lists], out=starts[1:])
    _settle(np.ascontiguousarray(p[todo]), ix, starts, np.concatenate([np.asarray(c, np.int64) for c in lists]), todo, out_p, out_d, out_t)
    return out_p, out_d, out_t


def _settle(q, ix: _Index, starts, cand, rows, out_p, out_d, out_t) -> None:
    a, b, c = np.empty((len(q), 3)), np.empty(len(q)), np.empty(len(q), np.int64)
    _nearest_of(q, ix.corners, ix.parent, starts, cand, a, b, c)
    out_p[rows], out_d[rows], out_t[rows] = a, b, c


@numba.njit(parallel=True, cache=True)
def _nearest_of(p, corners, parent, starts, cand, out_p, out_d, out_t):
    """For point i, the nearest of pieces cand[starts[i]:starts[i+1]]; its triangle is
    parent[piece] (of equals, the lowest triangle id)."""
    for i in numba.prange(len(p)):
        best = np.inf
        bt = -1
        bx = by = bz = 0.0
        for j in range(starts[i], starts[i + 1]):
            x, y, z = _on_triangle(p[i, 0], p[i, 1], p[i, 2], corners[cand[j]])
            t = parent[cand[j]]
            d = (x - p[i, 0]) ** 2 + (y - p[i, 1]) ** 2 + (z - p[i, 2]) ** 2
            if d < best or (d == best and t < bt):
                best, bt, bx, by, bz = d, t, x, y, z
        out_p[i, 0], out_p[i, 1], out_p[i, 2] = bx, by, bz
        out_d[i] = np.sqrt(best)
        out_t[i] = bt


@numba.njit(cache=True, inline="always")
def _on_triangle(px, py, pz, tri):
    """The point of triangle tri (3, 3) nearest to p (Ericson 2005, 5.1.5)."""
    ax, ay, az = tri[0, 0], tri[0, 1], tri[0, 2]
    abx, aby, abz = tri[1, 0] - ax, tri[1, 1] - ay, tri[1, 2] - az
    acx, acy, acz = tri[2, 0] - ax, tri[2, 1] - ay, tri[2, 2] - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return ax, ay, az
    bpx, bpy, bpz = px - tri[1, 0], py - tri[1, 1], pz - tri[1, 2]
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return tri[1, 0], tri[1, 1], tri[1, 2]
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return ax + v * abx, ay + v * aby, az + v * abz
    cpx, cpy, cpz = px - tri[2, 0], py - tri[2, 1], pz - tri[2, 2]
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return tri[2, 0], tri[2, 1], tri[2, 2]
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return ax + w * acx, ay + w * acy, az + w * acz
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return (tri[1, 0] + w * (tri[2, 0] - tri[1, 0]), tri[1, 1] + w * (tri[2, 1] - tri[1, 1]),
                tri[1, 2] + w * (tri[2, 2] - tri[1, 2]))
    s = va + vb + vc
    if s <= 0.0:  # a zero-area triangle that no region above claimed: the nearest of its edges
        return _on_degenerate(px, py, pz, tri)
    v, w = vb / s, vc / s
    return ax + abx * v + acx * w, ay + aby * v + acy * w, az + abz * v + acz * w


@numba.njit(cache=True)
def _on_degenerate(px, py, pz, tri):
    best = np.inf
    bx = by = bz = 0.0
    for e in range(3):
        a, b = tri[e], tri[(e + 1) % 3]
        dx, dy, dz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
        ll = dx * dx + dy * dy + dz * dz
        u = 0.0 if ll == 0.0 else min(1.0, max(0.0, ((px - a[0]) * dx + (py - a[1]) * dy + (pz - a[2]) * dz) / ll))
        x, y, z = a[0] + u * dx, a[1] + u * dy, a[2] + u * dz
        d = (x - px) ** 2 + (y - py) ** 2 + (z - pz) ** 2
        if d < best:
            best, bx, by, bz = d, x, y, z
    return bx, by, bz


__all__ = ["closest_point"]
