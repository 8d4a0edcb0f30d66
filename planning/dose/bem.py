"""The TMS E-field in nested compartments of piecewise-constant conductivity: a boundary-element
model (surface-charge formulation, constant elements, collocation at triangle centroids).

Quasi-static TMS: E = E_p + E_s, with E_p = -dA/dt the coil's free-space field and E_s the field
of the charges that build up on every conductivity interface (Heller & van Hulsteyn 1992; the
adjoint-double-layer form of Makarov et al. 2018, IEEE TBME 65:2675, Eq. 1-5, here written
in our own notation). With q = rho / eps0 (V/m) on the interfaces, n the outward normal and
sigma-/sigma+ the conductivities inside/outside, continuity of the normal current gives at
every interface point r

    q(r) = 2 kappa (E_p(r) . n + K[q](r)),   kappa = (sigma- - sigma+) / (sigma- + sigma+),
    K[q](r) = (1/4 pi) p.v. integral q(r') (r - r') . n(r) / |r - r'|^3 dS',

and the secondary field anywhere is E_s(r) = (1/4 pi) integral q(r') (r - r') / |r - r'|^3 dS'.
The outermost interface (air outside, kappa = 1) leaves the equation singular by the charge of
an isolated conductor, and a low-conductivity skull nearly so; `deflate` fixes every
interface's total charge at 0, which the physical solution has.

Quadrature: the centroid rule between far triangles; between near ones (centroid distance below
`NEAR_FACTOR` triangle sizes) the exact integral over the flat source triangle
(`triangle_field`), in the system matrix and at the field points alike (the near part at field
points is a sparse correction added to the fast centroid sum). The self term of a flat
triangle is 0.

Lengths in mm (the kernels are scale-free), E in V/m; E_p uses metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from stimnav.planning.dose.sphere import MU0_OVER_4PI

GALERKIN = True
NEAR_FACTOR = 2.5


@dataclass
class Elements:
    """Constant boundary elements: the triangles of every interface, stacked."""

    centroids_mm: np.ndarray  # (n, 3)
    normals: np.ndarray  # (n, 3) outward unit
    areas_mm2: np.ndarray  # (n,)
    kappa: np.ndarray  # (n,) (sigma_in - sigma_out) / (sigma_in + sigma_out)
    surface: np.ndarray  # (n,) index of the interface each triangle belongs to
    corners_mm: np.ndarray  # (n, 3, 3)

    @property
    def size_mm(self) -> np.ndarray:
        return np.sqrt(2.0 * self.areas_mm2)


def elements_from_surfaces(surfaces, sigma_in, sigma_out) -> Elements:
    """`surfaces`: list of (vertices_mm, faces) with outward winding; conductivities S/m."""
    cs, ns, as_, ks, ss, tri = [], [], [], [], [], []
    for i, (v, f) in enumerate(surfaces):
        t = np.asarray(v, float)[np.asarray(f, int)]
        cr = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        a2 = np.linalg.norm(cr, axis=1)
        cs.append(t.mean(axis=1))
        ns.append(cr / a2[:, None])
        as_.append(0.5 * a2)
        k = (sigma_in[i] - sigma_out[i]) / (sigma_in[i] + sigma_out[i])
        ks.append(np.full(len(t), k))
        ss.append(np.full(len(t), i))
        tri.append(t)
    return Elements(np.vstack(cs), np.vstack(ns), np.concatenate(as_), np.concatenate(ks),
                    np.concatenate(ss), np.vstack(tri))


def triangle_field(points: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Exact integral over flat triangles of (p - r') / |p - r'|^3 dS', (m, 3), for paired
    points (m, 3) and corners (m, 3, 3). Split into the gradient along the triangle's normal
    (minus its solid angle seen from p: van Oosterom & Strackee 1983, IEEE TBME 30:125) and the
    in-plane gradient, which the divergence theorem turns into edge integrals of 1/R
    (sum over edges of m_e log((R2 + s2) / (R1 + s1)), m_e the edge's outward in-plane normal)."""
    out = np.empty((len(points), 3))
    _triangle_field_kernel(np.ascontiguousarray(points, dtype=float), np.ascontiguousarray(corners, dtype=float), out)
    return out


@numba.njit(parallel=True, cache=True)
def _triangle_field_kernel(p, c, out):
    """`triangle_field` pair by pair (compiled: the near pairs number about a million a head)."""
    for i in numba.prange(p.shape[0]):
        v = np.empty((3, 3))
        ln = np.empty(3)
        for k in range(3):
            for d in range(3):
                v[k, d] = c[i, k, d] - p[i, d]
            ln[k] = np.sqrt(v[k, 0] ** 2 + v[k, 1] ** 2 + v[k, 2] ** 2)
        e1 = c[i, 1] - c[i, 0]
        e2 = c[i, 2] - c[i, 0]
        nx = e1[1] * e2[2] - e1[2] * e2[1]
        ny = e1[2] * e2[0] - e1[0] * e2[2]
        nz = e1[0] * e2[1] - e1[1] * e2[0]
        nn = np.sqrt(nx * nx + ny * ny + nz * nz)
        nx, ny, nz = nx / nn, ny / nn, nz / nn
        a, b, cc = v[0], v[1], v[2]
        num = a[0] * (b[1] * cc[2] - b[2] * cc[1]) + a[1] * (b[2] * cc[0] - b[0] * cc[2]) + a[2] * (b[0] * cc[1] - b[1] * cc[0])
        den = ln[0] * ln[1] * ln[2] + (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]) * ln[2] \
            + (a[0] * cc[0] + a[1] * cc[1] + a[2] * cc[2]) * ln[1] + (b[0] * cc[0] + b[1] * cc[1] + b[2] * cc[2]) * ln[0]
        omega = 2.0 * np.arctan2(num, den)
        ox, oy, oz = -omega * nx, -omega * ny, -omega * nz
        for k in range(3):
            k2 = (k + 1) % 3
            ex, ey, ez = v[k2, 0] - v[k, 0], v[k2, 1] - v[k, 1], v[k2, 2] - v[k, 2]
            le = np.sqrt(ex * ex + ey * ey + ez * ez)
            tx, ty, tz = ex / le, ey / le, ez / le
            mx, my, mz = ty * nz - tz * ny, tz * nx - tx * nz, tx * ny - ty * nx  # outward in-plane normal
            s1 = v[k, 0] * tx + v[k, 1] * ty + v[k, 2] * tz
            s2 = v[k2, 0] * tx + v[k2, 1] * ty + v[k2, 2] * tz
            l1, l2 = ln[k], ln[k2]
            # log((R2 + s2) / (R1 + s1)), written as log((R1 - s1) / (R2 - s2)) where s < 0 so no
            # term cancels (a point behind the edge on its line)
            if s1 + s2 >= 0:
                f = np.log((l2 + s2) / max(l1 + s1, 1e-300))
            else:
                f = np.log((l1 - s1) / max(l2 - s2, 1e-300))
            if not np.isfinite(f):  # p on the edge itself: its own edge's term drops
                f = 0.0
            ox += mx * f
            oy += my * f
            oz += mz * f
        out[i, 0] = ox
        out[i, 1] = oy
        out[i, 2] = oz


def _near_pairs(points: np.ndarray, el: Elements, exclude_self: bool = False):
    """(point index, element index) pairs closer than NEAR_FACTOR element sizes. Searched per
    band of element sizes (a factor 1.5 wide), each with its own largest triangle: one large
    triangle (a decimated skin's neck cap: 68 mm on IXI012) would otherwise make every pair a
    candidate, and a fine scalp would pay for a coarse skull."""
    pis, ejs = [], []
    tree = cKDTree(points)
    band = np.floor(np.log(el.size_mm) / np.log(1.5)).astype(int)
    for b in np.unique(band):
        idx = np.flatnonzero(band == b)
        m = tree.sparse_distance_matrix(cKDTree(el.centroids_mm[idx]), NEAR_FACTOR * float(el.size_mm[idx].max()),
                                        output_type="ndarray")
        pis.append(m["i"].astype(np.int64))
        ejs.append(idx[m["j"]])
    pi, ej = np.concatenate(pis), np.concatenate(ejs)
    d = np.linalg.norm(points[pi] - el.centroids_mm[ej], axis=1)
    keep = d < NEAR_FACTOR * el.size_mm[ej]
    if exclude_self:
        keep &= pi != ej
    return pi[keep], ej[keep]


def _kernel_vectors(points: np.ndarray, el: Elements, pi: np.ndarray, ej: np.ndarray, refined: bool) -> np.ndarray:
    """(1/4 pi) integral over element ej of (p - r') / |p - r'|^3 dS' for each pair, (m, 3)."""
    if not refined:
        R = points[pi] - el.centroids_mm[ej]
        r3 = np.einsum("ij,ij->i", R, R) ** 1.5
        return R * (el.areas_mm2[ej] / r3 / (4 * np.pi))[:, None]
    return triangle_field(points[pi], el.corners_mm[ej]) / (4 * np.pi)


# Dunavant's 6-point degree-4 rule on a triangle (barycentric weights of the corners, weights)
TEST_BARY = np.array([[0.445948490915965, 0.445948490915965, 0.108103018168070],
                      [0.445948490915965, 0.108103018168070, 0.445948490915965],
                      [0.108103018168070, 0.445948490915965, 0.445948490915965],
                      [0.091576213509771, 0.091576213509771, 0.816847572980459],
                      [0.091576213509771, 0.816847572980459, 0.091576213509771],
                      [0.816847572980459, 0.091576213509771, 0.091576213509771]])
TEST_W = np.array([0.223381589678011] * 3 + [0.109951743655322] * 3)


@numba.njit(parallel=True, fastmath=True, cache=True)
def _tested_matrix(x, w, cx, cy, cz, nrm, scale, out):
    """out[i, j] = scale_j sum_q w_q (x_iq - c_j) . n_i / |x_iq - c_j|^3 (test points x (n, Q, 3)
    on each target triangle, centroids c = (cx, cy, cz), scale = A / 4 pi), 0 on the diagonal.
    A row is summed in float64 over the test points one at a time, so the loop over the sources
    j runs over contiguous arrays and vectorises: 7x faster than a sum over q inside the loop
    over j, and the same float32 matrix to the bit (8,960 unknowns, measured)."""
    n = cx.shape[0]
    for i in numba.prange(n):
        row = np.zeros(n)
        n0, n1, n2 = nrm[i, 0], nrm[i, 1], nrm[i, 2]
        for k in range(x.shape[1]):
            x0, x1, x2, wk = x[i, k, 0], x[i, k, 1], x[i, k, 2], w[k]
            for j in range(n):
                rx = x0 - cx[j]
                ry = x1 - cy[j]
                rz = x2 - cz[j]
                r2 = rx * rx + ry * ry + rz * rz
                row[j] += wk * (rx * n0 + ry * n1 + rz * n2) / (r2 * np.sqrt(r2))
        row[i] = 0.0  # the self term (infinite for a test point at the centroid) is the near pairs' business
        for j in range(n):
            out[i, j] = scale[j] * row[j]


def _tested(x: np.ndarray, w: np.ndarray, el: "Elements", out: np.ndarray) -> None:
    cx, cy, cz = np.ascontiguousarray(np.asarray(el.centroids_mm, float).T)  # each row contiguous
    _tested_matrix(np.ascontiguousarray(x, float), np.ascontiguousarray(w, float), cx, cy, cz,
                   np.ascontiguousarray(el.normals, float), np.asarray(el.areas_mm2, float) * (0.25 / np.pi), out)


def system_matrix(el: Elements, galerkin: bool = GALERKIN, dtype=np.float64) -> np.ndarray:
    """M with M q = 2 kappa <E_p.n>: I - 2 kappa K, near pairs exact, deflated. With `galerkin`
    the near rows are the equation's mean over the target triangle (6 test points) instead of
    its value at the centroid. Made in place in one n x n array of `dtype` (float32 for the
    factorisation: 1.1 GB at 16,640 unknowns rather than three float64 copies)."""
    n = len(el.areas_mm2)
    K = np.empty((n, n), dtype)
    if galerkin:
        x = np.ascontiguousarray(np.einsum("qk,ikd->iqd", TEST_BARY, el.corners_mm))
        _tested(x, TEST_W, el, K)
    else:  # collocation: one test point, the centroid
        _tested(el.centroids_mm[:, None, :], np.ones(1), el, K)
    pi, ej = _near_pairs(el.centroids_mm, el, exclude_self=True)
    if galerkin:
        kn = np.zeros(len(pi))
        for b, w in zip(TEST_BARY, TEST_W):
            x = np.einsum("k,ikd->id", b, el.corners_mm[pi])
            kn += w * np.einsum("ij,ij->i", triangle_field(x, el.corners_mm[ej]), el.normals[pi]) / (4 * np.pi)
        K[pi, ej] = kn
    else:
        kv = _kernel_vectors(el.centroids_mm, el, pi, ej, refined=True)
        K[pi, ej] = np.einsum("ij,ij->i", kv, el.normals[pi])
    K *= (-2.0 * el.kappa[:, None]).astype(dtype)
    K[np.diag_indices(n)] += 1.0
    deflate(K, el)
    return K


def deflate(M: np.ndarray, el: Elements) -> None:
    """Add sum_k u_k v_k^T over the interfaces: v_k = interface k's area weights (its total
    charge), u_k its indicator. Every interface carries zero net charge (Gauss's law with no net
    current through it: the conductivity on either side is uniform along it), so the exact
    solution solves the deflated system too; the deflation removes the isolated-conductor mode
    (exact at the scalp, kappa = 1; nearly so inside a low-conductivity skull, kappa ~ 0.99),
    which otherwise amplifies the discretisation error by 1 / (1 - kappa)."""
    for k in np.unique(el.surface):
        idx = np.flatnonzero(el.surface == k)
        v = (el.areas_mm2[idx] / el.areas_mm2[idx].sum()).astype(M.dtype)
        if idx[-1] - idx[0] + 1 == len(idx):  # the interfaces are stacked: one block, in place
            M[idx[0]:idx[-1] + 1, idx[0]:idx[-1] + 1] += v[None, :]
        else:
            M[np.ix_(idx, idx)] += v[None, :]


def primary_field(points_mm: np.ndarray, dipoles_mm: np.ndarray, moments: np.ndarray, didt_a_per_us: float = 1.0) -> np.ndarray:
    """E_p = -dA/dt of magnetic dipoles in free space, (N, 3) V/m (A = mu0/4pi m x R / R^3)."""
    out = np.zeros((len(points_mm), 3))
    _primary_kernel(np.ascontiguousarray(points_mm, dtype=float) * 1e-3, np.ascontiguousarray(dipoles_mm, dtype=float) * 1e-3,
                    np.ascontiguousarray(moments, dtype=float), MU0_OVER_4PI * didt_a_per_us * 1e6, out)
    return out


@numba.njit(parallel=True, fastmath=True, cache=True)
def _primary_kernel(p, d, m, scale, out):
    dx, dy, dz = d[:, 0].copy(), d[:, 1].copy(), d[:, 2].copy()  # separate arrays: the loop vectorises
    mx, my, mz = m[:, 0].copy(), m[:, 1].copy(), m[:, 2].copy()
    for i in numba.prange(p.shape[0]):
        px, py, pz = p[i, 0], p[i, 1], p[i, 2]
        ex = 0.0
        ey = 0.0
        ez = 0.0
        for k in range(dx.shape[0]):
            rx = px - dx[k]
            ry = py - dy[k]
            rz = pz - dz[k]
            inv = 1.0 / np.sqrt(rx * rx + ry * ry + rz * rz)
            inv3 = inv * inv * inv
            ex += (my[k] * rz - mz[k] * ry) * inv3
            ey += (mz[k] * rx - mx[k] * rz) * inv3
            ez += (mx[k] * ry - my[k] * rx) * inv3
        out[i, 0] = -scale * ex
        out[i, 1] = -scale * ey
        out[i, 2] = -scale * ez


@numba.njit(parallel=True, fastmath=True, cache=True)
def _charge_field(p, cx, cy, cz, w, out):
    """out[i] = sum_j w_j (p_i - c_j) / |p_i - c_j|^3 (float32; w = q A / 4 pi). The sources
    are separate coordinate arrays so the inner loop vectorises."""
    n = cx.shape[0]
    for i in numba.prange(p.shape[0]):
        px, py, pz = p[i, 0], p[i, 1], p[i, 2]
        ex = np.float32(0.0)
        ey = np.float32(0.0)
        ez = np.float32(0.0)
        for j in range(n):
            rx = px - cx[j]
            ry = py - cy[j]
            rz = pz - cz[j]
            inv = np.float32(1.0) / np.sqrt(rx * rx + ry * ry + rz * rz)
            g = w[j] * inv * inv * inv
            ex += g * rx
            ey += g * ry
            ez += g * rz
        out[i, 0] = ex
        out[i, 1] = ey
        out[i, 2] = ez


@numba.njit(parallel=True, fastmath=True, cache=True)
def _charge_matrix(p, cx, cy, cz, w, out):
    """out[3i + k, j] = w_j (p_i - c_j)_k / |p_i - c_j|^3 (float32): `_charge_field` as a matrix."""
    n = cx.shape[0]
    for i in numba.prange(p.shape[0]):
        for j in range(n):
            rx = p[i, 0] - cx[j]
            ry = p[i, 1] - cy[j]
            rz = p[i, 2] - cz[j]
            inv = np.float32(1.0) / np.sqrt(rx * rx + ry * ry + rz * rz)
            g = w[j] * inv * inv * inv
            out[3 * i, j] = g * rx
            out[3 * i + 1, j] = g * ry
            out[3 * i + 2, j] = g * rz


class FieldPoints:
    """The secondary field at a fixed point set: a fast centroid sum plus a sparse near correction."""

    def __init__(self, points_mm: np.ndarray, el: Elements):
        self.points_mm = np.asarray(points_mm, float)
        self._p32 = np.ascontiguousarray(self.points_mm, dtype=np.float32)
        self._c32 = np.ascontiguousarray(el.centroids_mm, dtype=np.float32)
        self._cxyz = [np.ascontiguousarray(self._c32[:, k]) for k in range(3)]
        self._area = el.areas_mm2.astype(np.float32) / np.float32(4 * np.pi)
        pi, ej = _near_pairs(self.points_mm, el)
        corr = _kernel_vectors(self.points_mm, el, pi, ej, True) - _kernel_vectors(self.points_mm, el, pi, ej, False)
        n, P = len(el.areas_mm2), len(self.points_mm)
        rows = np.concatenate([3 * pi, 3 * pi + 1, 3 * pi + 2])
        self.near = sp.csr_matrix((corr.T.ravel().astype(np.float32), (rows, np.tile(ej, 3))), shape=(3 * P, n))

    def field(self, q: np.ndarray) -> np.ndarray:
        """(P, 3) V/m of element charges q (V/m)."""
        out = np.empty((len(self._p32), 3), np.float32)
        _charge_field(self._p32, *self._cxyz, (np.asarray(q, np.float32) * self._area), out)
        out += (self.near @ np.asarray(q, np.float32)).reshape(-1, 3)
        return out

    def dense_rows(self, start: int, stop: int) -> np.ndarray:
        """Rows 3 start .. 3 stop of the (3P, n) field operator, float32 (blocks bound the memory)."""
        out = np.empty((3 * (stop - start), len(self._area)), np.float32)
        _charge_matrix(self._p32[start:stop], *self._cxyz, self._area, out)
        out += self.near[3 * start:3 * stop].toarray()
        return out

    def dense(self) -> np.ndarray:
        """The (3P, n) matrix `field` applies (for checks on small point sets)."""
        R = self.points_mm[:, None] - self._c32[None].astype(float)
        r3 = np.einsum("ijk,ijk->ij", R, R) ** 1.5
        G = (R * (self._area.astype(float) / r3)[..., None]).transpose(0, 2, 1).reshape(-1, len(self._area))
        return G + self.near.toarray()


__all__ = ["Elements", "FieldPoints", "elements_from_surfaces", "primary_field", "system_matrix"]
