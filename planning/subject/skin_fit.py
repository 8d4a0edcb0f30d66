"""A new head's pose and size from its skin: a template skin fitted onto it by a similarity
transform (rotation, translation, one scale), e.g. to start an intensity registration of two
heads that lie differently in their scanners (planning.subject.mni).

Trimmed ICP (point-to-plane, linearised, the closest 80 % of pairs each pass) run briefly from
each of a grid of starting rotations (pitch +-40, yaw +-30, roll +-15 deg: a head's upper part is
nearly round, so from one start ICP slides into a wrong pitch or yaw that fits it almost as
well), each start's translation matching the tops, left-right and front-back middles of the two
heads' upper parts in the frame that start turns the template into; the best few refined with
all samples, the least trimmed RMS kept. On a copy of Colin 27's skin moved by a known
similarity (pitched 25 deg, 5 % smaller) it recovers the transform exactly (tests).
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import cKDTree

TRIM = 0.8
ITERATIONS = 25
COARSE_SAMPLES = 400
COARSE_ITERATIONS = 8
REFINED = 4  # the best coarse fits refined with all samples
UPPER_MM = 130.0  # the part of a head this far below its top is matched (skips neck and FOV cuts)


def fit_skin_similarity(template_skin: trimesh.Trimesh, skin: trimesh.Trimesh, samples: int = 1500,
                        seed: int = 0) -> tuple[np.ndarray, float]:
    """(4x4 similarity skin_from_template, RMS of the kept pairs in mm)."""
    rng = np.random.default_rng(seed)
    src = upper_part(np.asarray(template_skin.vertices), template_skin.bounds)
    src = src[rng.choice(len(src), min(samples, len(src)), replace=False)]
    dst_all, face = trimesh.sample.sample_surface(skin, 30000, seed=seed)
    normals = np.asarray(skin.face_normals)[face]
    tree = cKDTree(dst_all)
    lo, hi = skin.bounds
    dst_cut = dst_all[np.all((dst_all > lo + 2.0) & (dst_all < hi - 2.0), axis=1)]  # away from the field of view's cuts
    # A head's upper part is nearly round, so ICP from one start slides into a wrong pitch or yaw
    # that fits it almost as well: a coarse pass from every start of a grid, then the best few in full.
    coarse = src[rng.choice(len(src), min(COARSE_SAMPLES, len(src)), replace=False)]
    starts = []
    for rot0 in _start_rotations():
        # the two heads' upper parts matched (tops, left-right and front-back middles) in the frame
        # this start turns the template into: a translation off by centimetres turns into degrees
        q = dst_cut @ rot0
        shift = anchor(q[q[:, 2] > q[:, 2].max() - UPPER_MM]) - anchor(src)
        fit = _icp_planes(coarse, dst_all, normals, tree, rot0, rot0 @ shift, COARSE_ITERATIONS)
        starts.append(fit)
    starts.sort(key=lambda f: f[-1])
    best = min((_icp_planes(src, dst_all, normals, tree, f[1], f[2], ITERATIONS, f[0]) for f in starts[:REFINED]), key=lambda f: f[-1])
    s, rot, t, rms = best
    m = np.eye(4)
    m[:3, :3] = s * rot
    m[:3, 3] = t
    return m, rms


def _start_rotations() -> list[np.ndarray]:
    """Pitch -40..40 deg by 10, yaw -30..30 by 15, roll -15..15 by 15 (heads in scanners lie within these)."""
    out = []
    for p in range(-40, 41, 10):
        for y in range(-30, 31, 15):
            for r in (-15, 0, 15):
                out.append(turn(2, y) @ turn(1, r) @ turn(0, p))
    return out


def _icp_planes(src, dst, normals, tree, rot, t, iterations, s=1.0):
    """Trimmed point-to-plane ICP with one scale (Chen & Medioni 1992, linearised; the scale as a
    seventh unknown): it slides along a round head's surface, where point-to-point ICP crawls."""
    rms = np.inf
    for _ in range(iterations):
        p = s * src @ rot.T + t
        dist, idx = tree.query(p)
        keep = dist <= np.quantile(dist, TRIM)
        q, n, pk = dst[idx[keep]], normals[idx[keep]], p[keep]
        c = pk.mean(axis=0)
        a = np.hstack([np.cross(pk - c, n), n, ((pk - c) * n).sum(axis=1, keepdims=True)])
        b = ((q - pk) * n).sum(axis=1)
        x, *_ = np.linalg.lstsq(a, b, rcond=None)
        w, dt, ds = x[:3], x[3:6], x[6]
        d_rot = _rodrigues(w)
        # p -> (1 + ds) dR (p - c) + c + dt
        s, rot, t = s * (1 + ds), d_rot @ rot, (1 + ds) * d_rot @ (t - c) + c + dt
        rms = float(np.sqrt(np.mean(dist[keep] ** 2)))
    return s, rot, t, rms


def _rodrigues(w: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(w))
    if th < 1e-12:
        return np.eye(3)
    k = w / th
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * kx + (1 - np.cos(th)) * kx @ kx


def turn(axis: int, deg: float) -> np.ndarray:
    """3x3 rotation by `deg` about image axis `axis` (0 x, 1 y, 2 z)."""
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    i, j = [k for k in range(3) if k != axis]
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


def upper_part(p: np.ndarray, bounds: np.ndarray, margin_mm: float = 2.0) -> np.ndarray:
    """Points of the head's upper part, away from where the field of view cut it."""
    lo, hi = bounds
    inside = np.all((p > lo + margin_mm) & (p < hi - margin_mm), axis=1)
    return p[inside & (p[:, 2] > hi[2] - UPPER_MM)]


def anchor(p: np.ndarray) -> np.ndarray:
    """Left-right and front-back middles of the upper head, and its top."""
    return np.array([(p[:, 0].min() + p[:, 0].max()) / 2, (p[:, 1].min() + p[:, 1].max()) / 2, p[:, 2].max()])
