"""The bare least-squares rigid fit: Arun, Huang & Blostein 1987 with Umeyama's 1991 fix.

No input checks here (see `points.py`); this is the kernel that `points.fit_points` and the
Monte-Carlo TRE simulation share.  Works on one point set, shape (N, 3), or on a batch,
shape (..., N, 3), so a simulation can fit thousands of perturbed sets in one call.
"""

from __future__ import annotations

import numpy as np


def rigid_fit(a: np.ndarray, b: np.ndarray, weights: np.ndarray | None = None):
    """Least-squares R, t with a ~ R @ b + t.

    Returns (R, t, s, d): the rotation (..., 3, 3), translation (..., 3), the singular values
    s (..., 3) of the cross-covariance H (descending) and d = det(V U^T) (+1 or -1).  d = -1
    means the unconstrained orthogonal optimum is a reflection; R is then Umeyama's proper
    rotation (Umeyama 1991, Eq. 39-40: flip the axis of the smallest singular value).
    """
    if a.ndim == 2 and weights is None:
        return _rigid_fit_one(a, b)
    if weights is None:
        ca = a.mean(axis=-2)
        cb = b.mean(axis=-2)
        qa = a - ca[..., None, :]
        qb = b - cb[..., None, :]
        h = np.swapaxes(qb, -1, -2) @ qa
    else:
        w = weights / weights.sum(axis=-1, keepdims=True)
        ca = (w[..., :, None] * a).sum(axis=-2)
        cb = (w[..., :, None] * b).sum(axis=-2)
        qa = a - ca[..., None, :]
        qb = b - cb[..., None, :]
        h = np.swapaxes(qb * w[..., :, None], -1, -2) @ qa
    # Arun 1987, Eq. 11-13: H = U S V^T, X = V U^T.
    u, s, vt = np.linalg.svd(h)
    v = np.swapaxes(vt, -1, -2)
    ut = np.swapaxes(u, -1, -2)
    d = np.sign(np.linalg.det(v @ ut))
    d = np.where(d == 0, 1.0, d)
    v = v.copy()
    v[..., :, 2] *= d[..., None]
    r = v @ ut
    t = ca - (r @ cb[..., :, None])[..., 0]
    return r, t, s, d


def _rigid_fit_one(a: np.ndarray, b: np.ndarray):
    """The same fit for one unweighted set, without batch broadcasting (~3x faster)."""
    ca = a.sum(axis=0) / len(a)
    cb = b.sum(axis=0) / len(b)
    u, s, vt = np.linalg.svd((b - cb).T @ (a - ca))
    r = vt.T @ u.T
    d = 1.0 if np.linalg.det(r) >= 0 else -1.0
    if d < 0:
        r = (vt.T * [1.0, 1.0, -1.0]) @ u.T
    return r, ca - r @ cb, s, d


def to_matrix(r: np.ndarray, t: np.ndarray) -> np.ndarray:
    """4x4 homogeneous matrix (or a batch of them) from R and t."""
    m = np.zeros(r.shape[:-2] + (4, 4))
    m[..., :3, :3] = r
    m[..., :3, 3] = t
    m[..., 3, 3] = 1.0
    return m
