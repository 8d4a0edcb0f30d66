"""A skin (or skull) surface prepared once for placement: ray hits, patch normals, frames.

Every placement question ("where does this line leave the head?", "which way does the
scalp face under a coil of radius r?") is asked many times per plan, so the structures
are built once per mesh and every query is vectorised over points.

Patch normal (the "scalp patch of coil size" of Zorn et al. 2012, Sec. III-A): the
area-weighted mean of the surface normals within `radius_mm` of a point, with a smooth
taper w(d) = (1 - d^2/r^2)^2 so the normal varies smoothly as the point slides (which the
fixed-point placement needs). The integral is taken over quadrature samples: face
centres merged into cells of `cell_mm` (their area-normal vectors summed), which changes
the result by far less than the 2 deg tolerance while making a 35 mm patch ~6x cheaper.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import cKDTree

# Outward offset when a ray must start on the surface itself (avoids hitting its own facet).
_LIFT_MM = 1.0


class Surface:
    """A closed, outward-oriented triangle mesh with the look-ups placement needs."""

    def __init__(self, mesh: trimesh.Trimesh, cell_mm: float = 4.0) -> None:
        self.mesh = mesh
        self.vertices = np.asarray(mesh.vertices, dtype=float)
        self.faces = np.asarray(mesh.faces, dtype=np.int64)
        self.vertex_tree = cKDTree(self.vertices)
        fa = np.asarray(mesh.area_faces, float)
        fn = np.asarray(mesh.face_normals, float)
        # quadrature samples: face centres carrying their area normals, merged per cell
        centres = np.asarray(mesh.triangles_center, float)
        fan = fn * fa[:, None]
        cell = np.floor(centres / cell_mm).astype(np.int64)
        cell -= cell.min(axis=0)
        span = cell.max(axis=0) + 1
        key = (cell[:, 0] * span[1] + cell[:, 1]) * span[2] + cell[:, 2]
        _, inv = np.unique(key, return_inverse=True)
        inv = inv.ravel()
        m = inv.max() + 1
        w = np.bincount(inv, weights=fa, minlength=m) + 1e-300
        pos = np.stack([np.bincount(inv, weights=centres[:, i] * fa, minlength=m) for i in range(3)], 1)
        self._q_pos = pos / w[:, None]
        self._q_an = np.stack([np.bincount(inv, weights=fan[:, i], minlength=m) for i in range(3)], 1)
        self._q_tree = cKDTree(self._q_pos)
        self._vertex_normals = np.asarray(mesh.vertex_normals, float)
        self._vertex_patch: dict[float, np.ndarray] = {}
        self._geodesic = None

    def geodesic_solver(self):
        """potpourri3d's edge-flip geodesic solver on this surface, built on first use."""
        if self._geodesic is None:
            import potpourri3d as pp3d  # deferred: only paths over the scalp need it

            self._geodesic = pp3d.EdgeFlipGeodesicSolver(self.vertices, self.faces)
        return self._geodesic

    # --- normals -----------------------------------------------------------------------
    def patch_normal(self, points: np.ndarray, radius_mm: float) -> np.ndarray:
        """Unit patch normals (N, 3) at points on (or near) the surface; NaN where the
        patch holds no surface."""
        p = np.atleast_2d(np.asarray(points, float))
        if radius_mm <= 0:
            raise ValueError(f"patch radius must be > 0 mm (got {radius_mm})")
        lists = self._q_tree.query_ball_point(p, radius_mm, return_sorted=False)
        counts = np.fromiter((len(x) for x in lists), dtype=np.int64, count=len(lists))
        out = np.full((len(p), 3), np.nan)
        if counts.sum() == 0:
            return out
        idx = np.concatenate([np.asarray(x, dtype=np.int64) for x in lists])
        rows = np.repeat(np.arange(len(p)), counts)
        d2 = np.einsum("ij,ij->i", self._q_pos[idx] - p[rows], self._q_pos[idx] - p[rows])
        w = (1.0 - d2 / radius_mm**2) ** 2
        v = np.stack([np.bincount(rows, weights=self._q_an[idx, i] * w, minlength=len(p)) for i in range(3)], 1)
        n = np.linalg.norm(v, axis=1)
        good = n > 1e-12
        out[good] = v[good] / n[good, None]
        return out

    def local_normal(self, points: np.ndarray) -> np.ndarray:
        """The facet-scale normal: the vertex normal of the nearest vertex (for reports)."""
        _, i = self.vertex_tree.query(np.atleast_2d(points))
        return self._vertex_normals[i]

    def plane_fit_normal(self, point: np.ndarray, radius_mm: float) -> np.ndarray:
        """Least-squares plane through the raw skin vertices within `radius_mm`, oriented
        outward. An estimator independent of `patch_normal`, used to check it."""
        idx = self.vertex_tree.query_ball_point(np.asarray(point, float), radius_mm)
        pts = self.vertices[idx]
        _, _, vt = np.linalg.svd(pts - pts.mean(0), full_matrices=False)
        n = vt[2]
        return n if n @ self._vertex_normals[idx].sum(0) > 0 else -n

    # --- rays ---------------------------------------------------------------------------
    def first_hit(self, origins: np.ndarray, directions: np.ndarray, with_faces: bool = False):
        """Nearest hit of each ray with the surface: (points (N, 3), distances (N,)[, face
        index (N,)]); NaN, inf and -1 where a ray misses."""
        o = np.atleast_2d(np.asarray(origins, float))
        d = np.atleast_2d(np.asarray(directions, float))
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        pts = np.full(o.shape, np.nan)
        dist = np.full(len(o), np.inf)
        tri = np.full(len(o), -1, dtype=np.int64)
        if len(o):
            loc, iray, itri = self.mesh.ray.intersects_location(o, d, multiple_hits=False)
            if len(iray):
                pts[iray] = loc
                dist[iray] = np.einsum("ij,ij->i", loc - o[iray], d[iray])
                tri[iray] = itri
        return (pts, dist, tri) if with_faces else (pts, dist)

    def patch_normal_on(self, points: np.ndarray, faces: np.ndarray, radius_mm: float) -> np.ndarray:
        """Patch normals at points lying on the given faces: the vertices' patch normals
        (computed once per vertex and radius, on demand) interpolated barycentrically.
        The field is smooth on the patch scale, so this differs from `patch_normal` by
        hundredths of a degree at a fraction of the cost; iterations use it."""
        p = np.atleast_2d(points)
        f = self.faces[np.asarray(faces, dtype=np.int64)]
        cache = self._vertex_patch.get(radius_mm)
        if cache is None:
            cache = self._vertex_patch[radius_mm] = np.full(self.vertices.shape, np.nan)
        need = np.unique(f.ravel())
        need = need[np.isnan(cache[need, 0])]
        if len(need):
            cache[need] = self.patch_normal(self.vertices[need], radius_mm)
        bary = trimesh.triangles.points_to_barycentric(self.vertices[f], p)
        n = np.einsum("nk,nki->ni", bary, cache[f])
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    def project_along(self, points: np.ndarray, normals: np.ndarray, lift_mm: float = 30.0) -> np.ndarray:
        """Project points onto the surface along -normal (a ray from `lift_mm` outside)."""
        p = np.atleast_2d(points)
        n = np.atleast_2d(normals)
        hit, _ = self.first_hit(p + lift_mm * n, -n)
        return hit

    def axial_gap(self, centres: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """Distance from points outside (or on) the surface to it along -normal."""
        c = np.atleast_2d(centres)
        n = np.atleast_2d(normals)
        _, dist = self.first_hit(c + _LIFT_MM * n, -n)
        return dist - _LIFT_MM

    def contains(self, points: np.ndarray) -> np.ndarray:
        return np.asarray(self.mesh.contains(np.atleast_2d(points)), bool)

    def clearance(self, centres: np.ndarray, normals: np.ndarray, radius_mm: float) -> np.ndarray:
        """How far the surface stays behind a flat face of radius `radius_mm` through each
        centre with outward normal `normals`: min over the surface within the footprint
        (the quadrature samples, `cell_mm` apart) of its depth below the face plane (mm).
        Negative: the scalp rises through the face somewhere other than the centre (a
        non-convex spot, Zorn 2012 Sec. VI)."""
        c = np.atleast_2d(centres)
        n = np.atleast_2d(normals)
        lists = self._q_tree.query_ball_point(c, radius_mm, return_sorted=False)
        counts = np.fromiter((len(x) for x in lists), dtype=np.int64, count=len(lists))
        out = np.full(len(c), np.inf)
        if counts.sum() == 0:
            return out
        idx = np.concatenate([np.asarray(x, dtype=np.int64) for x in lists])
        rows = np.repeat(np.arange(len(c)), counts)
        depth = -np.einsum("ij,ij->i", self._q_pos[idx] - c[rows], n[rows])
        np.minimum.at(out, rows, depth)
        return out
        idx = np.concatenate([np.asarray(x, dtype=np.int64) for x in lists])
        rows = np.repeat(np.arange(len(c)), counts)
        depth = -np.einsum("ij,ij->i", self.vertices[idx] - c[rows], n[rows])
        # the ball holds the footprint's rim only to first order; the depth sign is what matters
        np.minimum.at(out, rows, depth)
        return out


_ATTR = "_stimnav_surfaces"


def surface_of(mesh: trimesh.Trimesh, cell_mm: float = 4.0) -> Surface:
    """The prepared `Surface` of a mesh, built once per mesh object. It is kept on the
    mesh itself, so it lives exactly as long as the mesh does."""
    cache = getattr(mesh, _ATTR, None)
    if cache is None:
        cache = {}
        setattr(mesh, _ATTR, cache)
    if cell_mm not in cache:
        cache[cell_mm] = Surface(mesh, cell_mm)
    return cache[cell_mm]


def forget_surface(mesh: trimesh.Trimesh) -> None:
    """Drop the prepared structures (after editing the mesh in place)."""
    if hasattr(mesh, _ATTR):
        delattr(mesh, _ATTR)


# --- frames on the surface -------------------------------------------------------------
POSTERIOR = np.array([0.0, -1.0, 0.0])
SUPERIOR = np.array([0.0, 0.0, 1.0])
# Below this |projection| the posterior direction is too close to the normal to define a
# reference (the forehead and occiput, normal within ~11.5 deg of the A-P axis).
_REF_MIN = 0.2


def reference_direction(normals: np.ndarray) -> np.ndarray:
    """The zero of `angle_deg`: the posterior direction (image -y) projected on the plane
    perpendicular to each outward normal; where that vanishes (normal within ~11.5 deg of
    the anterior-posterior axis) the superior direction times sign(n . anterior), which is
    the limit the posterior projection takes when approaching the forehead or the occiput
    over the top of the head."""
    n = np.atleast_2d(np.asarray(normals, float))
    r = POSTERIOR - np.outer(n @ POSTERIOR, np.ones(3)) * n
    norm = np.linalg.norm(r, axis=1)
    weak = norm < _REF_MIN
    if weak.any():
        alt = SUPERIOR * np.sign(n[weak, 1:2] + 1e-300)
        alt = alt - (np.einsum("ij,ij->i", alt, n[weak]))[:, None] * n[weak]
        r[weak] = alt
        norm[weak] = np.linalg.norm(alt, axis=1)
    return r / norm[:, None]


def handle_direction(normals: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    """Rotate the reference by `angle_rad` about the outward normal (right-hand rule:
    counter-clockwise seen from outside the head)."""
    n = np.atleast_2d(np.asarray(normals, float))
    a = np.broadcast_to(np.asarray(angle_rad, float), (len(n),))
    r = reference_direction(n)
    return np.cos(a)[:, None] * r + np.sin(a)[:, None] * np.cross(n, r)


def angle_of(normals: np.ndarray, handles: np.ndarray) -> np.ndarray:
    """Inverse of `handle_direction`: the angle (rad) of a tangent direction."""
    n = np.atleast_2d(normals)
    h = np.atleast_2d(handles)
    r = reference_direction(n)
    return np.arctan2(np.einsum("ij,ij->i", h, np.cross(n, r)), np.einsum("ij,ij->i", h, r))


def frames(origins: np.ndarray, z_axes: np.ndarray, x_axes: np.ndarray) -> np.ndarray:
    """(N, 4, 4) rigid frames with the given origin, z, and x (re-orthogonalised to z)."""
    o = np.atleast_2d(origins)
    z = np.atleast_2d(z_axes) / np.linalg.norm(np.atleast_2d(z_axes), axis=1, keepdims=True)
    x = np.atleast_2d(x_axes)
    x = x - np.einsum("ij,ij->i", x, z)[:, None] * z
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    T = np.zeros((len(o), 4, 4))
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2], T[:, :3, 3] = x, y, z, o
    T[:, 3, 3] = 1.0
    return T


def rotation_angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Angle (deg) of the rotation between matching (N, 3, 3) rotations."""
    tr = np.einsum("nij,nij->n", np.reshape(Ra, (-1, 3, 3)), np.reshape(Rb, (-1, 3, 3)))
    return np.degrees(np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0)))
