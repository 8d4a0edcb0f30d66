"""Where an operator digitises scalp points for surface refinement, as a sampler.

Navigators (Localite, Brainsight, the InVesalius/SimNIBS guides) have the operator trace the
forehead, the nose bridge around the nasion, the upper rims of the orbits, over the top and
the back of the head and behind the ears.  Those features curve in different directions,
which is what pins rotation on an otherwise near-spherical head.  On the built-in colin27
skin, 40 points at 1 mm (3-D RMS) leave 0.91 deg RMS rotation error when swept evenly over
the scalp cap above the nasion, 0.61 deg over the traced regions (100 trials,
benchmarks/bench_surface_accuracy.py; the first-order predictions are 0.85 and 0.60 deg).

`protocol_points` draws such a set from a skin mesh (image mm, RAS) and its nasion, LPA, RPA
and inion: a quota of points per region, spread within each region the way a stroke of the
pointer covers it (centroidal: a few Lloyd passes from a random start).  Regions are boxes in a head
frame built from the landmarks (origin between the ears, +y to the nasion, +z up), sized
for an adult head.  Skin within `fov_margin_mm` of the mesh's bounding box is left out:
a real head does not touch the image's field of view, so skin there is the flat cap where
the FOV cut the head (colin27: the face at y = 87 mm, the ears at |x| = 87 mm).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from stimnav.registration import frames

REQUIRED_LANDMARKS = ("nasion", "lpa", "rpa", "inion")
SAMPLES_PER_MM2 = 0.3  # density of the candidate sample the points are chosen from
LLOYD_PASSES = 8


@dataclass(frozen=True)
class Region:
    """A box in the head frame (mm): x to the right ear, y to the nasion, z up.

    y and z bounds are relative to the landmark named in `y_from` / `z_from` (its head-frame
    coordinate); `abs_x` mirrors the x bounds to both sides and splits the quota evenly.
    """

    name: str
    share: float  # fraction of the points
    x: tuple[float, float]
    y: tuple[float, float]
    z: tuple[float, float]
    y_from: str = "origin"
    z_from: str = "origin"
    abs_x: bool = False
    near: tuple[str, float] | None = None  # (landmark, radius mm): a ball instead of the box


# Shares of a 40-point set: forehead 8, nasion 4, orbits 6, top 5, back 7, behind ears 10.
PROTOCOL = (
    Region("forehead", 8 / 40, (-55, 55), (-45, 10), (15, 75), y_from="nasion", z_from="nasion"),
    Region("nasion", 4 / 40, (0, 0), (0, 0), (0, 0), near=("nasion", 15.0)),
    Region("orbit rims", 6 / 40, (15, 50), (-40, 10), (-3, 15), y_from="nasion", z_from="nasion", abs_x=True),
    Region("top", 5 / 40, (-200, 200), (-200, 200), (115, 300)),
    Region("back", 7 / 40, (-200, 200), (-60, 40), (-5, 70), y_from="inion", z_from="inion"),
    Region("behind ears", 10 / 40, (60, 200), (-45, -8), (-10, 30), y_from="ear", z_from="ear", abs_x=True),
)


def head_frame(landmarks) -> np.ndarray:
    """head_from_image (4x4): origin between LPA and RPA, x to RPA, y to the nasion, z up."""
    lpa, rpa, nas = (np.asarray(landmarks[k], dtype=float) for k in ("lpa", "rpa", "nasion"))
    origin = (lpa + rpa) / 2
    x = (rpa - lpa) / np.linalg.norm(rpa - lpa)
    y = nas - origin - np.dot(nas - origin, x) * x
    y /= np.linalg.norm(y)
    rot = np.vstack([x, y, np.cross(x, y)])
    m = np.eye(4)
    m[:3, :3] = rot
    m[:3, 3] = -rot @ origin
    return m


def hair_mask(points_image, landmarks, hairline_mm: float = 60.0) -> np.ndarray:
    """True where the skin at points (image mm) carries hair, on an adult head.

    Head frame (origin between the ears, y to the nasion, z up): the front above the hairline
    (hairline_mm above the nasion), the sides above the ears (z > 35 mm) behind the temples,
    and the back of the head (y < -30 mm) down to the nape (z > -40 mm).
    """
    h = head_frame(landmarks)
    hp = frames.apply(h, np.atleast_2d(points_image))
    nas = frames.apply(h, np.asarray(landmarks["nasion"], float))
    front = hp[:, 2] > nas[2] + hairline_mm
    sides = (hp[:, 1] < nas[1] - 60.0) & (hp[:, 2] > 35.0)
    back = (hp[:, 1] < -30.0) & (hp[:, 2] > -40.0)
    return front | sides | back


def protocol_points(skin: trimesh.Trimesh, landmarks, n: int = 40, rng=None, *,
                    regions=PROTOCOL, fov_margin_mm: float = 2.0) -> np.ndarray:
    """n points on the skin (image mm) over the traced regions; add the pointer noise yourself."""
    missing = [k for k in REQUIRED_LANDMARKS if k not in landmarks]
    if missing:
        raise ValueError(f"protocol_points needs landmarks {', '.join(missing)}: add them to the subject")
    if n < len(regions):
        raise ValueError(f"{n} points for {len(regions)} regions: ask for at least one per region")
    rng = np.random.default_rng(rng)
    count = int(np.ceil(skin.area * SAMPLES_PER_MM2))
    pts, _ = trimesh.sample.sample_surface(skin, count, seed=int(rng.integers(1 << 31)))
    lo, hi = skin.bounds
    pts = pts[np.all((pts > lo + fov_margin_mm) & (pts < hi - fov_margin_mm), axis=1)]
    h_from_i = head_frame(landmarks)
    hp = pts @ h_from_i[:3, :3].T + h_from_i[:3, 3]
    refs = {"origin": np.zeros(3), "ear": np.zeros(3)}
    for k in REQUIRED_LANDMARKS:
        refs[k] = h_from_i[:3, :3] @ np.asarray(landmarks[k], dtype=float) + h_from_i[:3, 3]
    refs["ear"] = (refs["lpa"] + refs["rpa"]) / 2

    quotas = _quotas([r.share for r in regions], n)
    chosen = []
    for region, k in zip(regions, quotas):
        mask = _in_region(hp, region, refs)
        if region.abs_x:
            sides = [mask & (hp[:, 0] < 0), mask & (hp[:, 0] > 0)]
            parts = [k // 2, k - k // 2]
        else:
            sides, parts = [mask], [k]
        for side, m in zip(sides, parts):
            ids = np.flatnonzero(side)
            if len(ids) < m:
                raise ValueError(f"skin has too little surface in region {region.name!r} (FOV cut?): "
                                 "use a skin that covers the forehead, ears and back of the head")
            chosen.extend(ids[_spread(pts[ids], m, rng)])
    return pts[np.array(chosen, dtype=int)]


def _in_region(hp: np.ndarray, r: Region, refs: dict) -> np.ndarray:
    if r.near is not None:
        return np.linalg.norm(hp - refs[r.near[0]], axis=1) < r.near[1]
    x = np.abs(hp[:, 0]) if r.abs_x else hp[:, 0]
    y = hp[:, 1] - refs[r.y_from][1]
    z = hp[:, 2] - refs[r.z_from][2]
    return ((x >= r.x[0]) & (x <= r.x[1]) & (y >= r.y[0]) & (y <= r.y[1])
            & (z >= r.z[0]) & (z <= r.z[1]))


def _quotas(shares, n: int) -> list[int]:
    """Integer counts proportional to shares, summing to n (largest remainders), >= 1 each."""
    s = np.asarray(shares, dtype=float)
    raw = s / s.sum() * n
    q = np.maximum(np.floor(raw).astype(int), 1)
    for i in np.argsort(raw - np.floor(raw))[::-1]:
        if q.sum() >= n:
            break
        q[i] += 1
    while q.sum() > n:
        q[np.argmax(q)] -= 1
    return q.tolist()


def _spread(p: np.ndarray, k: int, rng) -> np.ndarray:
    """k indices of p covering its region evenly: the candidates nearest to the centres of
    a few Lloyd (k-means) passes from k random candidates.  Unlike farthest-point order this
    does not crowd the region's rim; the random start keeps sets from repeating."""
    if k == 0:
        return np.zeros(0, dtype=int)
    centres = p[rng.choice(len(p), k, replace=False)]
    for _ in range(LLOYD_PASSES):
        label = cKDTree(centres).query(p)[1]
        for j in range(k):
            if np.any(label == j):
                centres[j] = p[label == j].mean(axis=0)
    idx = cKDTree(p).query(centres)[1]
    return np.unique(idx) if len(np.unique(idx)) == k else _distinct(idx, p, centres)


def _distinct(idx: np.ndarray, p: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Nearest candidates to the centres, each used once (rarely needed: centres that merged)."""
    tree, used, out = cKDTree(p), set(), []
    for c in centres:
        for i in tree.query(c, k=min(len(p), 8))[1]:
            if int(i) not in used:
                used.add(int(i))
                out.append(int(i))
                break
    return np.array(out)
