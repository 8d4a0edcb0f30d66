"""Clicks to surface points: viser gives a ray, the hit point is found here in Python."""

from __future__ import annotations

import numpy as np
import trimesh


def first_hit(mesh: trimesh.Trimesh, origin, direction) -> np.ndarray | None:
    """The nearest point where the ray origin + t * direction (t > 0) meets the mesh, or
    None if it misses. trimesh uses embreex when installed (~0.2 ms per ray)."""
    o = np.asarray(origin, float).reshape(1, 3)
    d = np.asarray(direction, float).reshape(1, 3)
    n = np.linalg.norm(d)
    if not np.isfinite(n) or n < 1e-12 or not np.all(np.isfinite(o)):
        return None
    d = d / n
    locs, ray_idx, _ = mesh.ray.intersects_location(o, d, multiple_hits=True)
    if len(locs) == 0:
        return None
    t = (locs - o) @ d[0]
    ahead = t > 1e-6
    if not np.any(ahead):
        return None
    return locs[ahead][np.argmin(t[ahead])]
