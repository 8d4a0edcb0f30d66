"""The E-field a TMS coil induces in a spherical head model (closed form, per A/us).

For magnetic dipoles outside a spherically symmetric conductor the induced field inside
has a closed form that depends neither on the conductivity nor on its radial profile, and
has no radial component (Heller & van Hulsteyn 1992, Biophys J 63:129, Eq. 13-15, by
reciprocity with Sarvas 1987, Phys Med Biol 32:11, Eq. 25-26). With the sphere centre as
origin, r the field point (inside), r0 a dipole of moment m (outside), a = r0 - r:

    F      = |a| (|r0| |a| + r0 . a)
    grad F = (|a|^2/|r0| + a.r0/|a| + 2|a| + 2|r0|) r0 - (|a| + 2|r0| + a.r0/|a|) r
    E(r)   = -(mu0 / 4 pi) dI/dt / F^2 * (F r x m - (m . grad F) r x r0)

(`grad F` is the gradient with respect to r0.) m in A m^2 per ampere of coil current, so
E is in V/m for the given dI/dt in A/s. stimnav's tests check this against an independent
spherical-harmonic solution of the primary field plus surface charges (homogeneous and
two-shell spheres), see tests/planning/dose/test_efield.py.

The sphere is fitted under the coil to the inner skull (or the skin) over a patch the
size of the coil (`fit_head_sphere`), as sphere-model navigators do; cortex points outside
that sphere get the formula's continuation, which is meaningless far from the coil but
small there.

Frames: `image_from_coil` is the tool pose of `planning.placement.coil` (origin on the contact face,
z into the head, x along the handle); dipoles come from `planning.dose.coil_models`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numba
import numpy as np

from stimnav.planning.dose.coil_models import CoilModel

MU0_OVER_4PI = 1e-7  # H/m


@dataclass(frozen=True)
class Sphere:
    centre_mm: np.ndarray
    radius_mm: float


def fit_sphere(points_mm: np.ndarray) -> Sphere:
    """Least-squares sphere through points (algebraic fit: |p|^2 = 2 c.p + k)."""
    p = np.asarray(points_mm, float)
    if len(p) < 4:
        raise ValueError("a sphere fit needs at least 4 points")
    A = np.c_[2.0 * p, np.ones(len(p))]
    sol, *_ = np.linalg.lstsq(A, np.einsum("ij,ij->i", p, p), rcond=None)
    c = sol[:3]
    r2 = sol[3] + c @ c
    if not np.isfinite(r2) or r2 <= 0:
        raise ValueError("the points do not fit a sphere (degenerate patch)")
    return Sphere(c, float(np.sqrt(r2)))


def fit_head_sphere(vertices_mm: np.ndarray, image_from_coil: np.ndarray, patch_radius_mm: float = 50.0) -> Sphere:
    """The sphere fitted to the head surface (inner skull or skin vertices) under the coil:
    the vertices within `patch_radius_mm` of the surface point nearest the coil axis."""
    v = np.asarray(vertices_mm, float)
    T = np.asarray(image_from_coil, float)
    c, z = T[:3, 3], T[:3, 2]
    rel = v - c
    along = rel @ z
    off_axis = np.linalg.norm(rel - along[:, None] * z, axis=1)
    ahead = along > 0
    if not ahead.any():
        raise ValueError("no head surface lies in front of the coil: is the pose facing the head?")
    # nearest the axis in front of the coil, within 10 mm of it; the closest such along z
    near = ahead & (off_axis < max(10.0, off_axis[ahead].min() + 1.0))
    anchor = v[near][np.argmin(along[near])]
    patch = v[np.linalg.norm(v - anchor, axis=1) < patch_radius_mm]
    s = fit_sphere(patch)
    if np.linalg.norm(c - s.centre_mm) <= s.radius_mm:
        raise ValueError("the coil lies inside the fitted head sphere: check the pose (is it on the scalp?)")
    return s


@numba.njit(cache=True, fastmath=True)
def _efield_kernel(p, d, m, scale, out):
    """p (N, 3) field points, d (K, 3) dipoles, both in m from the sphere centre; m (K, 3)
    moments; out (N, 3) -= scale * sum_k (...)/F^2 (module docstring). The dipole loop is
    branch-free over structure-of-arrays copies so LLVM vectorises it."""
    n = p.shape[0]
    k = d.shape[0]
    dx = np.ascontiguousarray(d[:, 0])
    dy = np.ascontiguousarray(d[:, 1])
    dz = np.ascontiguousarray(d[:, 2])
    mx = np.ascontiguousarray(m[:, 0])
    my = np.ascontiguousarray(m[:, 1])
    mz = np.ascontiguousarray(m[:, 2])
    nr0 = np.sqrt(dx * dx + dy * dy + dz * dz)
    inv_nr0 = 1.0 / nr0
    mr0 = mx * dx + my * dy + mz * dz
    for i in range(n):
        rx, ry, rz = p[i, 0], p[i, 1], p[i, 2]
        ex = 0.0
        ey = 0.0
        ez = 0.0
        for j in range(k):
            ax = dx[j] - rx
            ay = dy[j] - ry
            az = dz[j] - rz
            na2 = ax * ax + ay * ay + az * az
            na = np.sqrt(na2)
            ar0 = ax * dx[j] + ay * dy[j] + az * dz[j]
            # F > 0 for every field point inside the sphere (|r| < |r0|); the floor only
            # keeps a point on a dipole's outward ray (outside the model) finite
            F = max(na * (nr0[j] * na + ar0), 1e-30)
            q = ar0 / max(na, 1e-15)
            c0 = na2 * inv_nr0[j] + q + 2.0 * (na + nr0[j])
            c1 = na + 2.0 * nr0[j] + q
            mgF = c0 * mr0[j] - c1 * (mx[j] * rx + my[j] * ry + mz[j] * rz)
            inv = 1.0 / F
            g = mgF * inv * inv
            # (F r x m - (m . grad F) r x r0) / F^2
            ex += (ry * mz[j] - rz * my[j]) * inv - g * (ry * dz[j] - rz * dy[j])
            ey += (rz * mx[j] - rx * mz[j]) * inv - g * (rz * dx[j] - rx * dz[j])
            ez += (rx * my[j] - ry * mx[j]) * inv - g * (rx * dy[j] - ry * dx[j])
        out[i, 0] -= scale * ex
        out[i, 1] -= scale * ey
        out[i, 2] -= scale * ez


def efield_dipoles(
    points_mm: np.ndarray, dipoles_mm: np.ndarray, moments: np.ndarray, sphere: Sphere, didt_a_per_us: float = 1.0
) -> np.ndarray:
    """(N, 3) V/m at points (image mm) from dipoles (image mm, A m^2 per A) in the sphere."""
    c = np.asarray(sphere.centre_mm, float)
    p = (np.atleast_2d(np.asarray(points_mm, float)) - c) * 1e-3
    d = (np.atleast_2d(np.asarray(dipoles_mm, float)) - c) * 1e-3
    m = np.ascontiguousarray(np.atleast_2d(moments), dtype=float)
    out = np.zeros_like(p)
    _efield_kernel(np.ascontiguousarray(p), np.ascontiguousarray(d), m, MU0_OVER_4PI * didt_a_per_us * 1e6, out)
    return out


def coil_dipoles(coil: CoilModel, image_from_coil: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The coil's dipoles in image mm and their moments (A m^2 per A) in image axes."""
    T = np.asarray(image_from_coil, float)
    p, m = coil.dipoles()
    return p @ T[:3, :3].T + T[:3, 3], m @ T[:3, :3].T


# Beyond FAR_MM from the coil centre a coarser dipole grid of the same windings changes the
# field by < 0.4 % of the cortex peak (tests/planning/dose/test_efield.py measures it) and cuts
# the live cortex map's cost about 1.7 times.
FAR_MM = 60.0
FAR_RINGS, FAR_SECTORS = 2, 16


def efield_at(
    points_mm: np.ndarray,
    image_from_coil: np.ndarray,
    coil: CoilModel,
    didt_a_per_us: float = 1.0,
    sphere: Sphere | None = None,
    exact: bool = False,
) -> np.ndarray:
    """E (N, 3) in V/m at image-mm points for the coil at `image_from_coil`, for a coil
    current changing at `didt_a_per_us` A/us, in `sphere` (see `fit_head_sphere`).
    `exact=False` uses the coarser dipole grid for points beyond FAR_MM from the coil."""
    if sphere is None:
        raise ValueError("efield_at needs the head sphere: fit one with fit_head_sphere(vertices, image_from_coil)")
    p = np.atleast_2d(np.asarray(points_mm, float))
    d, m = coil_dipoles(coil, image_from_coil)
    far_model = replace(coil, rings=FAR_RINGS, sectors=FAR_SECTORS)
    if exact or len(far_model.dipoles()[0]) >= len(d):
        return efield_dipoles(p, d, m, sphere, didt_a_per_us)
    far = np.linalg.norm(p - np.asarray(image_from_coil, float)[:3, 3], axis=1) > FAR_MM
    out = np.empty_like(p)
    out[~far] = efield_dipoles(p[~far], d, m, sphere, didt_a_per_us)
    if far.any():
        fd, fm = coil_dipoles(far_model, image_from_coil)
        out[far] = efield_dipoles(p[far], fd, fm, sphere, didt_a_per_us)
    return out


def normal_component(e: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """E . n for unit normals (N, 3): positive along the normal (outward for a cortex mesh)."""
    n = np.asarray(normals, float)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    return np.einsum("ij,ij->i", e, n)


def rotate_about_axis(image_from_coil: np.ndarray, angles_rad: np.ndarray) -> np.ndarray:
    """(A, 4, 4) poses turned about the coil's own z axis (self-rotation) by each angle."""
    T = np.asarray(image_from_coil, float)
    a = np.asarray(angles_rad, float)
    Rz = np.zeros((len(a), 4, 4))
    Rz[:, 0, 0] = Rz[:, 1, 1] = np.cos(a)
    Rz[:, 0, 1] = -np.sin(a)
    Rz[:, 1, 0] = np.sin(a)
    Rz[:, 2, 2] = Rz[:, 3, 3] = 1.0
    return T @ Rz


def mso_percent(e_per_a_us_v_m: float, wanted_v_m: float, didt_at_100_a_per_us: float = 100.0) -> float:
    """% of the stimulator's output for `wanted_v_m` at a point where 1 A/us gives
    `e_per_a_us_v_m`, given the dI/dt the stimulator reaches with this coil at 100 %."""
    if not (e_per_a_us_v_m > 0 and didt_at_100_a_per_us > 0 and wanted_v_m > 0):
        raise ValueError("%MSO needs a positive field per A/us, a positive wanted field and a positive dI/dt at 100 %")
    return 100.0 * wanted_v_m / (e_per_a_us_v_m * didt_at_100_a_per_us)


__all__ = [
    "Sphere",
    "coil_dipoles",
    "efield_at",
    "efield_dipoles",
    "fit_head_sphere",
    "fit_sphere",
    "mso_percent",
    "normal_component",
    "rotate_about_axis",
]
