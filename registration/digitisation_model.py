"""What a pointer meets on a real head, as a simulator with known truth (tests, benchmarks).

`digitise(skin, landmarks, model, image_from_tracker, rng)` returns the tracker-space data an
operator would acquire on a subject whose skin (image mm) and landmarks are known:

- scalp points where navigators have them traced (`digitisation.protocol_points`), each
  with 3-D RMS pointer noise `pointer_noise_mm`, pressed into the scalp by a compression
  drawn uniformly from `compression_mm`, and lifted off it by hair where there is hair;
- hair: over the vault (above a hairline `hairline_mm` above the nasion at the front, above
  the ears at the sides, the back of the head down to the nape), none on the forehead, face
  and ears.  Each point in hair is lifted along the skin normal by hair_mm * U(1 - spread,
  1 + spread) (a pointer rests on a compressed layer whose thickness varies from stroke to
  stroke); the hairline height is drawn per head;
- landmarks touched where the operator thinks they are: the image landmark plus a
  definition error of 3-D RMS `landmark_error_mm[name]` (the tragus/ear points are several
  mm ambiguous, the nasion ~2 mm), plus pointer noise;
- optionally the electrodes of an EEG cap (`cap_mm` > 0): positions over the upper head
  (a 10-20-like grid) sitting `cap_mm` above the skin, with pointer noise.

What real sessions add (issue 29; MNE's "sample" subject: 139 Polhemus points a median 1.97 mm,
p90 4.9 mm, max 31 mm from a T1-derived skin under the lab's expert transform), all off by
default, all on in `REAL_SESSION`:

- `scatter_mm` (lo, hi): extra point-to-skin scatter along the normal, Gaussian with a
  standard deviation drawn per session in [lo, hi] (a Polhemus stylus on a soft, moving
  scalp; 2-5 mm in real sets);
- `outlier_fraction` of the points lifted off by `outlier_mm` (lo, hi) (neck, ears, a slipped
  pointer: up to 30 mm);
- `below_fov_fraction` of the points on the neck below the T1's field of view: taken at the
  lowest skin of the back and moved straight down by `below_fov_mm`, so no skin lies under them;
- `skin_error_mm` (lo, hi): the skin model itself is off, a smooth field along the normal of
  RMS drawn per session in [lo, hi] (segmentation threshold, partial volume: 0.5-1 mm).  The
  points are digitised on the true skin, the fit sees the model.

Everything is in the head frame of `digitisation.head_frame` (origin between the ears, +y to
the nasion, +z up).  Truth comes back with the data (`on_hair`, `lift_mm`, the skin points).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from stimnav.registration import frames
from stimnav.registration.digitisation import hair_mask, head_frame, protocol_points

DEFAULT_LANDMARK_ERROR_MM = {"nasion": 2.0, "lpa": 5.0, "rpa": 5.0, "inion": 4.0, "vertex": 4.0}


@dataclass(frozen=True)
class DigitisationModel:
    hair_mm: float = 3.0  # mean lift of a pointer resting on hair (0-5 mm)
    hair_spread: float = 0.3  # per-point lift is hair_mm * U(1 - spread, 1 + spread)
    hairline_mm: tuple[float, float] = (50.0, 70.0)  # forehead hairline above the nasion, drawn per head
    pointer_noise_mm: float = 1.0  # 3-D RMS
    compression_mm: tuple[float, float] = (0.0, 1.0)  # pointer pressing into the soft scalp
    landmark_error_mm: dict = field(default_factory=lambda: dict(DEFAULT_LANDMARK_ERROR_MM))
    cap_mm: float = 0.0  # EEG electrodes this far above the skin (0: no cap)
    n_points: int = 60
    n_electrodes: int = 32
    scatter_mm: tuple[float, float] = (0.0, 0.0)  # per-session SD of the extra normal scatter
    outlier_fraction: float = 0.0
    outlier_mm: tuple[float, float] = (5.0, 30.0)
    below_fov_fraction: float = 0.0
    below_fov_mm: tuple[float, float] = (5.0, 30.0)
    skin_error_mm: tuple[float, float] = (0.0, 0.0)  # RMS of the skin model's own smooth error


# A real lab's session as the MNE sample set shows it (see the module doc).
REAL_SESSION = DigitisationModel(scatter_mm=(2.0, 5.0), outlier_fraction=0.05, below_fov_fraction=0.03,
                                 skin_error_mm=(0.5, 1.0), n_points=139)


@dataclass(frozen=True)
class Digitisation:
    points_tracker: np.ndarray  # (N, 3) scalp points as digitised
    on_hair: np.ndarray  # (N,) bool, truth
    lift_mm: np.ndarray  # (N,) true offset along the normal (hair lift minus compression)
    skin_points_image: np.ndarray  # (N, 3) the skin points under the pointer (truth)
    landmarks_tracker: dict  # name -> (3,) as touched
    electrodes_tracker: np.ndarray  # (M, 3), empty without a cap
    hairline_mm: float  # this head's forehead hairline above the nasion


def digitise(skin: trimesh.Trimesh, landmarks, model: DigitisationModel, image_from_tracker: np.ndarray,
             rng=None, normals=None) -> Digitisation:
    """Simulated acquisition on a subject (skin and landmarks in image mm); see the module doc."""
    rng = np.random.default_rng(rng)
    tracker_from_image = frames.invert(image_from_tracker)
    skin_pts = protocol_points(skin, landmarks, model.n_points, rng)
    nrm = _normals(skin, skin_pts) if normals is None else normals(skin_pts)
    hairline = float(rng.uniform(*model.hairline_mm))
    on_hair = hair_mask(skin_pts, landmarks, hairline)
    lift = np.where(on_hair, model.hair_mm * rng.uniform(1 - model.hair_spread, 1 + model.hair_spread, len(skin_pts)), 0.0)
    lift -= rng.uniform(*model.compression_mm, len(skin_pts))
    lift += _real_offsets(rng, model, skin_pts, landmarks)
    pts = skin_pts + nrm * lift[:, None] + _noise(rng, model.pointer_noise_mm, skin_pts.shape)
    pts = _below_fov(rng, model, skin, pts)

    touched = {}
    for name, p in landmarks.items():
        err = model.landmark_error_mm.get(name, 4.0)
        touched[name] = frames.apply(tracker_from_image, np.asarray(p, float) + _noise(rng, err, (3,))
                                     + _noise(rng, model.pointer_noise_mm, (3,)))

    elec = np.zeros((0, 3))
    if model.cap_mm > 0:
        e = cap_sites(skin, landmarks, model.n_electrodes)
        elec = e + _normals(skin, e) * model.cap_mm + _noise(rng, model.pointer_noise_mm, e.shape)
        elec = frames.apply(tracker_from_image, elec)
    return Digitisation(
        points_tracker=frames.apply(tracker_from_image, pts),
        on_hair=on_hair,
        lift_mm=lift,
        skin_points_image=skin_pts,
        landmarks_tracker=touched,
        electrodes_tracker=elec,
        hairline_mm=hairline,
    )


def _real_offsets(rng, model: DigitisationModel, skin_pts, landmarks) -> np.ndarray:
    """Per point offset along the normal (mm): skin-model error + scatter + the outlier tail."""
    n = len(skin_pts)
    out = np.zeros(n)
    if model.skin_error_mm[1] > 0:
        out += smooth_field(rng, skin_pts, landmarks, rng.uniform(*model.skin_error_mm))
    if model.scatter_mm[1] > 0:
        out += rng.normal(scale=rng.uniform(*model.scatter_mm), size=n)
    k = int(round(model.outlier_fraction * n))
    if k:
        out[rng.choice(n, k, replace=False)] += rng.uniform(*model.outlier_mm, k)
    return out


def smooth_field(rng, pts, landmarks, rms_mm: float) -> np.ndarray:
    """A smooth random field over the head (values at pts, RMS rms_mm over them).

    A sum of six plane waves in direction from the head centre, wavelength ~ a quarter of a
    great circle: the low-order shape of a segmentation error (a threshold a little high over
    the vault, a little low at the temples), not per-point noise.
    """
    h = head_frame(landmarks)
    u = frames.apply(h, pts)
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    f = np.zeros(len(pts))
    for _ in range(6):
        v = rng.normal(size=3)
        f += np.cos(3.0 * u @ (v / np.linalg.norm(v)) + rng.uniform(0, 2 * np.pi))
    f -= f.mean()
    rms = np.sqrt(np.mean(f**2))
    return f * (rms_mm / rms) if rms > 0 else f


def _below_fov(rng, model: DigitisationModel, skin: trimesh.Trimesh, pts: np.ndarray) -> np.ndarray:
    """Replace a fraction of the points by neck points below the image's field of view."""
    k = int(round(model.below_fov_fraction * len(pts)))
    if not k:
        return pts
    lo = skin.bounds[0][2]
    v = skin.vertices[skin.vertices[:, 2] < lo + 15.0]  # the lowest skin: the neck at the FOV cut
    v = v[np.abs(v[:, 0] - np.median(v[:, 0])) < 40.0] if len(v) > 3 * k else v
    pick = v[rng.choice(len(v), k, replace=len(v) < k)]
    neck = pick - np.outer(rng.uniform(*model.below_fov_mm, k) + (pick[:, 2] - lo), [0.0, 0.0, 1.0])
    out = pts.copy()
    out[rng.choice(len(pts), k, replace=False)] = neck + _noise(rng, model.pointer_noise_mm, neck.shape)
    return out


def cap_sites(skin: trimesh.Trimesh, landmarks, n: int) -> np.ndarray:
    """n skin points (image mm) spread over the head above the ear line, as a cap's electrodes.

    Rays from the head-frame origin lifted 20 mm, on a Fibonacci spiral over the upper
    hemisphere down to 10 deg below it, cast outward to the skin (their last crossing).
    """
    h = head_frame(landmarks)
    i_from_h = frames.invert(h)
    k = np.arange(n) + 0.5
    z = 1 - k / n * (1 + np.sin(np.radians(10)))  # cos(polar angle) from 1 to -sin(10 deg)
    phi = k * np.pi * (3 - np.sqrt(5))
    d = np.stack([np.sqrt(1 - z**2) * np.cos(phi), np.sqrt(1 - z**2) * np.sin(phi), z], axis=1)
    origin = frames.apply(i_from_h, np.array([0.0, 0.0, 20.0]))
    dirs = d @ i_from_h[:3, :3].T
    locs, ray, _ = skin.ray.intersects_location(np.repeat(origin[None], n, 0), dirs)
    out = np.full((n, 3), np.nan)
    dist = np.linalg.norm(locs - origin, axis=1)
    for j in range(n):
        hit = ray == j
        if hit.any():
            out[j] = locs[hit][np.argmax(dist[hit])]
    return out[np.all(np.isfinite(out), axis=1)]


def _normals(skin: trimesh.Trimesh, pts: np.ndarray) -> np.ndarray:
    """Outward unit normals of the skin at points on it (the nearest face's)."""
    _, _, tri = trimesh.proximity.closest_point(skin, pts)
    return skin.face_normals[tri]


def _noise(rng, rms_3d: float, shape) -> np.ndarray:
    """Isotropic Gaussian error of 3-D RMS rms_3d (per-axis sigma rms / sqrt 3)."""
    return rng.normal(scale=rms_3d / np.sqrt(3), size=shape)
