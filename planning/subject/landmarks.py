"""Anatomical landmarks: reading them from files, and finding them on a skin surface.

The finders assume a head in an MNI-like frame (RAS, origin near the anterior commissure),
as the built-in subjects are; for other subjects the landmarks come from a file.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import trimesh

from stimnav.planning.files.bounded_read import read_text
from stimnav.planning.files.csv_rows import csv_rows

# MNE's fsaverage fiducials (mne/data/fsaverage/fsaverage-fiducials.fif, MNI305 mm) mapped to
# MNI152 with FreeSurfer's published MNI305 -> MNI152 matrix: priors for where the
# pre-auricular points and the nasion sit on an MNI-space head.
MNI152_FROM_MNI305 = np.array(
    [
        [0.9975, -0.0073, 0.0176, -0.0429],
        [0.0146, 1.0009, -0.0024, 1.5496],
        [-0.0130, -0.0093, 0.9971, 1.1840],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
FSAVERAGE_FIDUCIALS_MNI305 = {
    "lpa": np.array([-80.61612, -29.088753, -41.31077]),
    "nasion": np.array([1.4676304, 85.067154, -34.836113]),
    "rpa": np.array([84.36285, -28.502764, -41.277435]),
}

LANDMARK_METHOD = (
    "Found on the skin extracted from the T1 (planning.subject.landmarks.find_landmarks). "
    "nasion: on the midsagittal skin profile, the deepest (least anterior) point of the "
    "anterior profile within 15 mm in z of the fsaverage nasion prior, i.e. the concavity "
    "between forehead and nose. inion: the most posterior point of the midsagittal profile "
    "for z in [-40, 40] mm (external occipital protuberance). vertex: the highest skin point. "
    "lpa/rpa (pre-auricular points): MNE's fsaverage fiducials mapped MNI305 -> MNI152 "
    "(FreeSurfer's matrix), then projected onto this skin along the lateral (x) axis: the first "
    "skin hit of a ray from outside the head at the prior's y and z."
)


class LandmarkError(ValueError):
    """A landmarks file cannot be read."""


def mni152_from_mni305(p: np.ndarray) -> np.ndarray:
    return MNI152_FROM_MNI305[:3, :3] @ p + MNI152_FROM_MNI305[:3, 3]


def find_landmarks(skin: trimesh.Trimesh, priors: dict[str, np.ndarray] | None = None,
                   inion_rule: str = "most-posterior") -> dict[str, np.ndarray]:
    """nasion, lpa, rpa, inion, vertex on an MNI-space skin mesh (image mm).

    `priors` (MNI-frame points, e.g. a template's landmarks carried over by a registration)
    replace the fsaverage priors: the nasion window is centred on the prior nasion's z, the
    inion window on the prior inion's z, and the pre-auricular rays start at the priors' y, z.
    inion_rule "at-prior" (with an inion prior) takes the posterior midline skin at the prior's
    height instead of the most posterior point of the window: the protuberance (Iz) sits below
    the occiput's bulge, which the most posterior point climbs to.
    """
    priors = priors or {}
    prof = _midsagittal_points(skin)
    nas_prior = priors.get("nasion", mni152_from_mni305(FSAVERAGE_FIDUCIALS_MNI305["nasion"]))
    # A registered prior is good to a few mm (the fsaverage one is not): narrower windows keep a
    # sloping forehead or a bulging occiput from pulling the point to a window's edge.
    nasion = _deepest_anterior(prof, z_center=nas_prior[2], half_window=8.0 if "nasion" in priors else 15.0)
    z_inion, half = (float(priors["inion"][2]), 12.0) if "inion" in priors else (0.0, 40.0)
    post = prof[(prof[:, 1] < 0) & (np.abs(prof[:, 2] - z_inion) <= half)]
    if len(post) == 0:
        raise LandmarkError("no posterior midline skin between z = -40 and 40 mm: cannot place the inion")
    if inion_rule == "at-prior" and "inion" in priors:
        level = post[np.abs(post[:, 2] - z_inion) <= 1.0]
        post = level if len(level) else post
    inion = post[np.argmin(post[:, 1])]
    if "vertex" in priors:
        # The top of the head is flat: its highest point moves centimetres with a degree of
        # tilt, so with a prior the vertex is the skin above it (a vertical ray at its x, y).
        vertex = vertical_hit(skin, priors["vertex"][0], priors["vertex"][1])
    else:
        vertex = np.asarray(skin.vertices[np.argmax(skin.vertices[:, 2])], float)
    out = {"nasion": nasion, "inion": inion, "vertex": vertex}
    for side, sign in (("lpa", -1.0), ("rpa", 1.0)):
        prior = priors.get(side, mni152_from_mni305(FSAVERAGE_FIDUCIALS_MNI305[side]))
        out[side] = lateral_hit(skin, prior[1], prior[2], sign)
    return {k: np.asarray(v, float) for k, v in out.items()}


def _midsagittal_points(skin: trimesh.Trimesh) -> np.ndarray:
    sec = skin.section(plane_origin=[0.0, 0.0, 0.0], plane_normal=[1.0, 0.0, 0.0])
    if sec is None:
        raise LandmarkError("the skin does not cross the midsagittal plane x = 0: is it in MNI-like space?")
    # Densify the section's segments so the profile extremes are not limited by vertex spacing.
    pts = []
    for ent in sec.entities:
        p = np.asarray(sec.vertices[ent.points])
        for a, b in zip(p[:-1], p[1:]):
            n = max(2, int(np.ceil(np.linalg.norm(b - a) / 0.25)))
            pts.append(a + np.linspace(0.0, 1.0, n)[:, None] * (b - a))
    return np.concatenate(pts)


def _deepest_anterior(prof: np.ndarray, z_center: float, half_window: float) -> np.ndarray:
    ant = prof[(prof[:, 1] > 0) & (np.abs(prof[:, 2] - z_center) <= half_window)]
    if len(ant) == 0:
        raise LandmarkError("no anterior midline skin near the nasion prior: cannot place the nasion")
    # The anterior profile: for each 1 mm z bin the most anterior skin point.
    bins = np.round(ant[:, 2]).astype(int)
    front = {}
    for p, b in zip(ant, bins):
        if b not in front or p[1] > front[b][1]:
            front[b] = p
    prof_pts = np.array([front[b] for b in sorted(front)])
    return prof_pts[np.argmin(prof_pts[:, 1])]


def lateral_hit(skin: trimesh.Trimesh, y: float, z: float, sign: float) -> np.ndarray:
    """First skin point hit by a ray from far outside at (sign * big, y, z) toward the midline."""
    start = np.array([sign * 500.0, y, z])
    loc, _, _ = skin.ray.intersects_location([start], [[-sign, 0.0, 0.0]])
    if len(loc) == 0:
        raise LandmarkError(f"no skin at y = {y:.1f}, z = {z:.1f} mm on the {'right' if sign > 0 else 'left'} side")
    return loc[np.argmax(sign * loc[:, 0])]


def vertical_hit(skin: trimesh.Trimesh, x: float, y: float) -> np.ndarray:
    """The highest skin point on the vertical line at (x, y)."""
    loc, _, _ = skin.ray.intersects_location([[x, y, 1000.0]], [[0.0, 0.0, -1.0]])
    if len(loc) == 0:
        raise LandmarkError(f"no skin above x = {x:.1f}, y = {y:.1f} mm: cannot place the vertex")
    return loc[np.argmax(loc[:, 2])]


def read_landmarks(path: str | Path) -> dict[str, np.ndarray]:
    """Landmarks from CSV (`name,x,y,z`), JSON ({name: [x, y, z]}) or a 3D Slicer
    markups file (`.mrk.json`, control points with labels, LPS or RAS)."""
    path = Path(path)
    if not path.is_file():
        raise LandmarkError(f"landmarks file not found: {path}")
    text = read_text(path, errors="replace")
    try:
        if path.name.lower().endswith(".json"):
            out = _landmarks_from_json(json.loads(text), path.name)
        else:
            out = _landmarks_from_csv(text, path.name)
    except json.JSONDecodeError as e:
        raise LandmarkError(f"{path.name} is not valid JSON (line {e.lineno}: {e.msg})") from None
    if not out:
        raise LandmarkError(f"{path.name} holds no landmarks")
    for k, v in out.items():
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise LandmarkError(f"{path.name}: landmark {k!r} must be three finite numbers (mm)")
    return out


def _landmarks_from_csv(text: str, label: str) -> dict[str, np.ndarray]:
    rows = [r for r in csv_rows(text.splitlines(), label) if r and not r[0].lstrip().startswith("#")]
    if not rows:
        return {}
    header = [h.strip().lower() for h in rows[0]]
    if header[:4] != ["name", "x", "y", "z"]:
        raise LandmarkError(f"{label}: the header must be name,x,y,z (got {','.join(rows[0])})")
    out: dict[str, np.ndarray] = {}
    for i, r in enumerate(rows[1:], start=2):
        if len(r) < 4:
            raise LandmarkError(f"{label} line {i}: expected name,x,y,z")
        name = r[0].strip()
        if name in out:
            raise LandmarkError(f"{label} line {i}: landmark {name!r} appears twice")
        try:
            out[name] = np.array([float(v) for v in r[1:4]])
        except ValueError:
            raise LandmarkError(f"{label} line {i}: x, y, z must be numbers (mm)") from None
    return out


def _landmarks_from_json(raw, label: str) -> dict[str, np.ndarray]:
    if isinstance(raw, dict) and "markups" in raw:
        out = {}
        for mk in raw["markups"]:
            lps = str(mk.get("coordinateSystem", "LPS")).upper() == "LPS"
            for cp in mk.get("controlPoints", []):
                p = np.array(cp["position"], float)
                out[str(cp.get("label") or cp.get("id"))] = p * np.array([-1, -1, 1]) if lps else p
        return out
    if isinstance(raw, dict):
        try:
            return {str(k): np.array(v, float) for k, v in raw.items()}
        except (TypeError, ValueError):
            raise LandmarkError(f"{label}: expected {{name: [x, y, z]}}") from None
    raise LandmarkError(f"{label}: expected {{name: [x, y, z]}} or a Slicer markups file")


# A new subject: the template's landmarks carried through the MNI warp are the priors; the subject's
# skin is put into the warp's affine MNI frame (midline at x = 0, RAS axes), each landmark is
# placed there by its definition above, and mapped back. An affine maps points on the skin's
# faces to points on its faces, so the landmarks lie on the skin in image mm whatever the
# head's position in the scanner.
SUBJECT_LANDMARK_METHOD = (
    "Found automatically (planning.subject.landmarks.find_subject_landmarks): Colin 27's landmarks carried onto this head by "
    "the ANTs registration (affine + SyN), then re-placed on this head's own skin in the "
    "registration's affine MNI frame by the definitions of planning.subject.landmarks.find_landmarks "
    "(nasion: deepest midline point of the anterior profile within 8 mm in z of the prior; inion: most "
    "posterior midline point within 12 mm in z of the prior; vertex: the skin above the prior (vertical ray); lpa/rpa: first skin "
    "hit of a lateral ray at the prior's y, z), mapped back to image mm."
)


def find_subject_landmarks(skin: trimesh.Trimesh, warp, template_landmarks: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """nasion, inion, vertex, lpa, rpa on `skin` (image mm) for a subject registered by `warp`."""
    M = warp.mni_from_image()
    names = list(template_landmarks)
    carried = warp.mni_to_image(np.array([template_landmarks[k] for k in names], float))
    priors = {k: M[:3, :3] @ p + M[:3, 3] for k, p in zip(names, carried)}
    skin_mni = skin.copy()
    skin_mni.apply_transform(M)
    found = find_landmarks(skin_mni, priors=priors)
    inv = np.linalg.inv(M)
    return {k: inv[:3, :3] @ p + inv[:3, 3] for k, p in found.items()}
