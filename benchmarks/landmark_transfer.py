"""Landmarks on a new head's skin, carried over from a template head that has them.

Used to give the real (IXI) heads the nasion, ears and inion that the digitisation model
and the benchmarks need.  Method: a similarity transform (rotation, translation, one scale)
of the template skin onto the new skin by trimmed ICP (point-to-point, Umeyama 1991 with
scale, the closest 80 % of pairs each pass), from a start that matches the tops, the
left-right centres and the front-back middles of the two heads' upper parts (both skins in
RAS-like image axes), and from it turned 20 deg about each axis (the best trimmed RMS wins);
the template landmarks mapped by it and put on the nearest point of the new skin.  The
nasion is then moved to the deepest point of the new face's midline profile (the skin point
of least y within 3 mm of the plane halfway between the ears, within 20 mm in z of the mapped
nasion): the nasion is the notch between forehead and nose, and a template without a nose
(colin27's field of view cuts it) places it only to within a centimetre.  Accuracy is that of a 7-parameter head-shape match, a few mm: a landmark
definition error of the kind the operator's own picking has, which the tests state.

planning.subject.skin_fit recovers a head's pose more exactly (point-to-plane from a grid of starts;
this point-to-point match from seven starts is 12-23 deg off on a pitched copy of the template
itself), and starts the subject pipeline's registration; but on IXI012 it puts these carried
landmarks further from those the pipeline finds (up to 39 mm against 19 mm), so the hair
benchmark's heads keep this match, as measured for issue 19.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from stimnav.planning.subject.skin_fit import anchor as _anchor
from stimnav.planning.subject.skin_fit import turn as _turn
from stimnav.planning.subject.skin_fit import upper_part as _upper

TRIM = 0.8
ITERATIONS = 25


def similarity_fit(a: np.ndarray, b: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(s, R, t) minimising sum |s R b + t - a|^2 (Umeyama 1991, Eq. 40-42)."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    qa, qb = a - ca, b - cb
    u, d, vt = np.linalg.svd(qa.T @ qb / len(a))
    sign = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2] = -1
    rot = u @ np.diag(sign) @ vt
    var_b = (qb**2).sum() / len(b)
    s = float((d * sign).sum() / var_b)
    return s, rot, ca - s * rot @ cb


def transfer_landmarks(template_skin: trimesh.Trimesh, template_landmarks, skin: trimesh.Trimesh,
                       samples: int = 1500, seed: int = 0) -> tuple[dict, np.ndarray, float]:
    """(landmarks on `skin`, 4x4 similarity skin_from_template, RMS of the kept pairs in mm)."""
    rng = np.random.default_rng(seed)
    src = _upper(np.asarray(template_skin.vertices), template_skin.bounds)
    src = src[rng.choice(len(src), min(samples, len(src)), replace=False)]
    dst_all, _ = trimesh.sample.sample_surface(skin, 30000, seed=seed)
    tree = cKDTree(dst_all)
    dst_upper = _upper(dst_all, skin.bounds)
    t0 = _anchor(dst_upper) - _anchor(src)
    c = src.mean(axis=0) + t0
    best = None
    for axis, deg in [(0, 0)] + [(a, d) for a in range(3) for d in (-20, 20)]:
        rot0 = _turn(axis, deg)
        fit = _icp(src, dst_all, tree, rot0, c - rot0 @ (src.mean(axis=0) + t0) + t0)
        if best is None or fit[-1] < best[-1]:
            best = fit
    s, rot, t, rms = best
    m = np.eye(4)
    m[:3, :3] = s * rot
    m[:3, 3] = t
    names = list(template_landmarks)
    mapped = np.array([template_landmarks[k] for k in names], float) @ m[:3, :3].T + m[:3, 3]
    on_skin, _, _ = trimesh.proximity.closest_point(skin, mapped)
    out = dict(zip(names, on_skin))
    if {"nasion", "lpa", "rpa"} <= set(out):
        out["nasion"] = _nasion_notch(dst_all, out)
    return out, m, rms


def _icp(src, dst, tree, rot, t):
    s = 1.0
    rms = np.inf
    for _ in range(ITERATIONS):
        dist, idx = tree.query(s * src @ rot.T + t)
        keep = dist <= np.quantile(dist, TRIM)
        s, rot, t = similarity_fit(dst[idx[keep]], src[keep])
        rms = float(np.sqrt(np.mean(dist[keep] ** 2)))
    return s, rot, t, rms


def _nasion_notch(pts: np.ndarray, lm: dict) -> np.ndarray:
    """The deepest point of the face's midline profile near the mapped nasion (see the module doc)."""
    lpa, rpa, nas = (np.asarray(lm[k], float) for k in ("lpa", "rpa", "nasion"))
    x = (rpa - lpa) / np.linalg.norm(rpa - lpa)
    mid = (lpa + rpa) / 2
    fwd = nas - mid - np.dot(nas - mid, x) * x
    fwd /= np.linalg.norm(fwd)
    up = np.cross(x, fwd)
    rel = pts - mid
    on_plane = np.abs(rel @ x) < 3.0
    near = on_plane & (np.abs((pts - nas) @ up) < 20.0) & ((pts - nas) @ fwd > -25.0)
    if near.sum() < 5:
        return nas
    cand = pts[near]
    h = (cand - mid) @ up
    depth = (cand - mid) @ fwd
    # the front surface at each height (the most forward point), then its least forward height
    bins = np.round(h / 2.0)
    front = {b: cand[bins == b][np.argmax(depth[bins == b])] for b in np.unique(bins)}
    return min(front.values(), key=lambda p: float((p - mid) @ fwd))
