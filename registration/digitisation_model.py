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
    pts = skin_pts + nrm * lift[:, None] + _noise(rng, model.pointer_noise_mm, skin_pts.shape)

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
