"""Small rigid-motion helpers on 4x4 `a_from_b` matrices (mm, rad) for the simulated room.

Plain numpy: these run inside 1 kHz loops on 3x3/4x4 matrices, where numpy's per-call cost
matters more than generality. `log_so3`'s body is a compiled function (`log_so3_floats`) so
that compiled controller kernels use the same one.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


def skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def exp_so3(w) -> np.ndarray:
    """Rotation matrix of the rotation vector `w` (axis * angle, rad), Rodrigues' formula
    R = I + A [w]x + B [w]x^2 with A = sin(th)/th, B = (1 - cos(th))/th^2, written out on
    floats (this runs per tracker frame and per head-motion sample)."""
    x, y, z = float(w[0]), float(w[1]), float(w[2])
    th2 = x * x + y * y + z * z
    if th2 < 1e-12:  # series: A = 1 - th^2/6, B = 1/2 - th^2/24
        A, B = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0
    else:
        th = math.sqrt(th2)
        A, B = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    c = 1.0 - B * th2
    return np.array([
        [c + B * x * x, B * x * y - A * z, B * x * z + A * y],
        [B * x * y + A * z, c + B * y * y, B * y * z - A * x],
        [B * x * z - A * y, B * y * z + A * x, c + B * z * z],
    ])


def exp_so3_many(w: np.ndarray, vectorised: bool = False) -> np.ndarray:
    """`exp_so3` of each row of an (n, 3) array: (n, 3, 3)."""
    w = np.asarray(w, float)
    if len(w) <= 8 and not vectorised:  # a few markers per frame: the float formula per row beats ~25 numpy calls
        return np.array([exp_so3(x) for x in w]).reshape(len(w), 3, 3)
    th2 = np.einsum("ij,ij->i", w, w)
    small = th2 < 1e-12
    th = np.sqrt(np.where(small, 1.0, th2))
    A = np.where(small, 1.0 - th2 / 6.0, np.sin(th) / th)
    B = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(th)) / np.where(small, 1.0, th2))
    x, y, z = w[:, 0], w[:, 1], w[:, 2]
    R = B[:, None, None] * (w[:, :, None] * w[:, None, :])
    R[:, 0, 1] -= A * z
    R[:, 1, 0] += A * z
    R[:, 0, 2] += A * y
    R[:, 2, 0] -= A * y
    R[:, 1, 2] -= A * x
    R[:, 2, 1] += A * x
    d = 1.0 - B * th2
    R[:, 0, 0] += d
    R[:, 1, 1] += d
    R[:, 2, 2] += d
    return R


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector (rad) of a rotation matrix; the inverse of `exp_so3` for angles < pi."""
    R = np.ascontiguousarray(R, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(f"log_so3 needs a 3x3 rotation matrix, got shape {R.shape}")
    return np.array(log_so3_floats(R))


@njit(cache=True)
def log_so3_floats(R):
    """`log_so3` of a 3x3 float64 array, as three floats (callable from compiled code)."""
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    th = math.acos(max(-1.0, min(1.0, c)))
    vx, vy, vz = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]
    if th < 1e-7:
        return 0.5 * vx, 0.5 * vy, 0.5 * vz
    if math.pi - th < 1e-5:
        # Near pi the antisymmetric part vanishes: the axis from the symmetric part
        # B = (R + I) / 2, its largest diagonal column, signed by what is left of v.
        i = 0
        for j in range(1, 3):
            if R[j, j] > R[i, i]:
                i = j
        bi = 0.5 * (R[i, i] + 1.0)
        r = math.sqrt(max(bi, 1e-300))
        ax, ay, az = 0.5 * R[0, i] / r, 0.5 * R[1, i] / r, 0.5 * R[2, i] / r
        if i == 0:
            ax = bi / r
        elif i == 1:
            ay = bi / r
        else:
            az = bi / r
        if ax * vx + ay * vy + az * vz < 0:
            ax, ay, az = -ax, -ay, -az
        k = th / math.sqrt(ax * ax + ay * ay + az * az)
        return k * ax, k * ay, k * az
    k = th / (2.0 * math.sin(th))
    return k * vx, k * vy, k * vz


def rotation_angle(R: np.ndarray) -> float:
    """Angle (rad) of a rotation matrix."""
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    return math.acos(max(-1.0, min(1.0, c)))


def make_pose(R: np.ndarray | None = None, p: np.ndarray | None = None) -> np.ndarray:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if p is not None:
        T[:3, 3] = p
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 (transpose of the rotation, no general inverse)."""
    Ti = np.empty((4, 4))
    Rt = T[:3, :3].T
    Ti[:3, :3] = Rt
    Ti[:3, 3] = Rt @ -T[:3, 3]
    Ti[3] = (0.0, 0.0, 0.0, 1.0)
    return Ti


def pose_difference(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(translation distance in mm, rotation angle in rad) between two poses of one frame
    expressed in the same parent frame."""
    dp = a[:3, 3] - b[:3, 3]
    return float(math.sqrt(float(dp @ dp))), rotation_angle(a[:3, :3].T @ b[:3, :3])


def is_rigid(T: np.ndarray, tol: float = 1e-6) -> bool:
    T = np.asarray(T)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    return (
        np.allclose(R.T @ R, np.eye(3), atol=tol)
        and abs(np.linalg.det(R) - 1.0) < tol
        and np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=tol)
    )
