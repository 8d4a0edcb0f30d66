"""Small rigid-motion helpers on 4x4 `a_from_b` matrices (mm, rad) for the simulated room.

Plain numpy: these run inside 1 kHz loops on 3x3/4x4 matrices, where numpy's per-call cost
matters more than generality.
"""

from __future__ import annotations

import math

import numpy as np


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
    R = np.asarray(R, float)
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()  # floats: cheaper than indexing
    c = max(-1.0, min(1.0, 0.5 * (r00 + r11 + r22 - 1.0)))
    th = math.acos(c)
    v = (r21 - r12, r02 - r20, r10 - r01)
    if th < 1e-7:
        return np.array((0.5 * v[0], 0.5 * v[1], 0.5 * v[2]))
    if math.pi - th < 1e-5:
        v = np.array(v)
        # Near pi the antisymmetric part vanishes: take the axis from the symmetric part.
        B = 0.5 * (R + np.eye(3))
        i = int(np.argmax(np.diag(B)))
        axis = B[:, i] / math.sqrt(max(B[i, i], 1e-300))
        if np.dot(axis, v) < 0:
            axis = -axis
        return th * axis / np.linalg.norm(axis)
    k = th / (2.0 * math.sin(th))
    return np.array((k * v[0], k * v[1], k * v[2]))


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
