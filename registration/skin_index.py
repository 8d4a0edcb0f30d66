"""Nearest-point queries on a skin mesh: a dense oriented sample in a scipy KD-tree.

ICP needs, for each digitised scalp point, the closest skin point and the skin normal there.
Exact closest-point queries on the 40k-face built-in skin (trimesh.proximity, rtree) cost
~0.3 s per 200 points; a cKDTree over a sample 0.7 mm apart answers in ~1 ms.  The tangent
plane at the nearest samples (smoothed vertex normals, so it follows the smooth head rather
than the facets) is within 0.1 mm of the exact facet distance for points within 3 mm of
the skin.  The index is built once per mesh (~0.3 s) and cached.
"""

from __future__ import annotations

import weakref

import numpy as np
import trimesh
from scipy.spatial import cKDTree

DEFAULT_SPACING_MM = 0.7
NEIGHBOURS = 6
# Passes of neighbour averaging of the vertex normals.  On a decimated marching-cubes skin the
# raw normals scatter by a few degrees; on a near-spherical head that scatter fakes a
# constraint on rotation (p x n != 0), which would make the ICP covariance optimistic.
NORMAL_SMOOTHING = 3

_CACHE: "weakref.WeakKeyDictionary[trimesh.Trimesh, tuple]" = weakref.WeakKeyDictionary()


class SkinIndex:
    """Points on the skin with unit outward normals (interpolated vertex normals)."""

    def __init__(self, mesh: trimesh.Trimesh, spacing_mm: float = DEFAULT_SPACING_MM, seed: int = 0):
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise ValueError("skin must be a non-empty triangle mesh (trimesh.Trimesh)")
        if not np.all(np.isfinite(mesh.vertices)):
            raise ValueError("skin mesh has NaN or infinite vertices")
        count = int(np.ceil(mesh.area / spacing_mm**2))
        pts, face, bary = trimesh.sample.sample_surface(mesh, count, return_barycentric=True, seed=seed)
        vertex_normals = _smoothed_normals(mesh, NORMAL_SMOOTHING)
        vn = vertex_normals[mesh.faces[face]]  # (count, 3 corners, 3)
        nrm = np.einsum("ij,ijk->ik", bary, vn)
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        self.points = np.vstack([pts, mesh.vertices])
        self.normals = np.vstack([nrm, vertex_normals])
        self.tree = cKDTree(self.points)
        self.spacing_mm = spacing_mm

    def nearest(self, p: np.ndarray, k: int = NEIGHBOURS):
        """For points (M, 3): a foot point (M, 3), the normal there (M, 3), distance to it (M,).

        The tangent plane is blended from the k nearest samples (Gaussian weights of width
        one spacing): with k = 1 the plane jumps from sample to sample, and ICP then cycles
        between assignments instead of settling.
        """
        dist, idx = self.tree.query(p, k=k)
        if k == 1:
            return self.points[idx], self.normals[idx], dist
        w = np.exp(-0.5 * ((dist - dist[:, :1]) / self.spacing_mm) ** 2)
        w /= w.sum(axis=1, keepdims=True)
        q = np.einsum("mk,mkj->mj", w, self.points[idx])
        n = np.einsum("mk,mkj->mj", w, self.normals[idx])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        return q, n, np.linalg.norm(p - q, axis=1)

    def signed_distance(self, p: np.ndarray) -> np.ndarray:
        """Tangent-plane distance (mm) of points to the skin; > 0 outside (along the normal)."""
        q, n, _ = self.nearest(p)
        return np.einsum("ij,ij->i", p - q, n)


def _smoothed_normals(mesh: trimesh.Trimesh, passes: int) -> np.ndarray:
    n = np.array(mesh.vertex_normals, dtype=float)
    if passes <= 0:
        return n
    e = mesh.edges_unique
    for _ in range(passes):
        acc = n.copy()  # each vertex plus its edge neighbours
        np.add.at(acc, e[:, 0], n[e[:, 1]])
        np.add.at(acc, e[:, 1], n[e[:, 0]])
        n = acc / np.linalg.norm(acc, axis=1, keepdims=True)
    return n


def skin_index(mesh: trimesh.Trimesh, spacing_mm: float = DEFAULT_SPACING_MM) -> SkinIndex:
    """The SkinIndex of a mesh, built on first use and reused while the mesh is unchanged."""
    key = (hash(mesh), spacing_mm)  # trimesh's hash changes when vertices or faces change
    hit = _CACHE.get(mesh)
    if hit is not None and hit[0] == key:
        return hit[1]
    index = SkinIndex(mesh, spacing_mm)
    _CACHE[mesh] = (key, index)
    return index
