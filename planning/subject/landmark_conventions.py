"""Where labs put the landmarks: published conventions, each as MNI152 points, placed on any head.

A landmark is a definition before it is a point: the "pre-auricular point" of a 10-20 lab, the
LPA of SPM's template and MNE's fsaverage LPA lie up to 25 mm apart on the same head, and a
registration or a 10-10 cap built on one convention while the operator touches another
inherits the whole difference (DESIGN.md, "Landmark definitions disagree").  So a subject
records the convention its landmarks follow (`SubjectManifest.landmark_convention`), and the
operator can pick the lab's own (`--landmark-convention`).

Each convention gives nasion, inion, lpa and rpa in MNI152 mm, as published:

- `jurcak2007` (default; aliases `10-20`, `10-10`, `preauricular`): the four fiducials the
  unambiguous-illustrative 10-10 system was built from on the MNI152 head (Jurcak, Tsuzuki &
  Dan 2007, NeuroImage 34:1600; as tabulated by SimNIBS 4,
  resources/ElectrodeCaps_MNI/EEG10-10_UI_Jurak_2007.csv): Nz the skin nasion, Iz the
  inion (external occipital protuberance), LPA/RPA the pre-auricular points of Okamoto et al.
  2004 (in front of the tragus, at the root of the zygomatic arch).
- `spm` (alias `spm12`): SPM12's template fiducials (spm_eeg_inv_mesh / the coregistration
  batch defaults: nas 1, 85, -41; lpa -83, -20, -65; rpa 83, -20, -65), lower at the ears,
  where many MEG labs touch them; SPM defines no inion, so Iz as above.
- `mne` (aliases `fsaverage`, `neuromag`): MNE's fsaverage fiducials (what
  `mne.coreg.get_mni_fiducials` estimates for a subject of a Neuromag/MNE lab), MNI305
  mapped to MNI152; the inion as stimnav placed it before (the most posterior midline point).

`place_landmarks` carries a convention's points onto a head through its MNI mapping (the
nonlinear warp of a built subject; the identity for the MNI-space built-ins), puts the skin
into the mapping's affine MNI frame (midline x = 0, RAS axes) and snaps each point onto the
skin there by its definition (`landmarks.find_landmarks`): the nasion to the notch of the
midline profile, the inion to the skin of the posterior midline at the carried point's height,
the ears along the lateral axis, the vertex to the skin above its prior; then maps back.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from stimnav.planning.subject.landmarks import FSAVERAGE_FIDUCIALS_MNI305, find_landmarks, mni152_from_mni305

JURCAK_MNI = {  # SimNIBS's MNI152 table of Jurcak 2007 UI, fiducial rows
    "nasion": (0.0, 82.9, -43.0),
    "inion": (0.0, -116.2, -30.5),
    "lpa": (-79.6, -20.6, -48.6),
    "rpa": (80.6, -20.6, -48.1),
}
SPM_MNI = {"nasion": (1.0, 85.0, -41.0), "lpa": (-83.0, -20.0, -65.0), "rpa": (83.0, -20.0, -65.0),
           "inion": JURCAK_MNI["inion"]}


@dataclass(frozen=True)
class LandmarkConvention:
    name: str
    mni: dict  # name -> (3,) MNI152 mm
    inion: str  # "at-prior": the posterior midline skin at the prior's height; "most-posterior"
    touch: dict  # name -> what the operator touches (the pointer protocol)
    source: str


_TOUCH_PA = {
    "nasion": "the nasion: the deepest point of the notch between forehead and nose",
    "inion": "the inion: the external occipital protuberance (the bump at the back of the skull, Iz)",
    "lpa": "the left pre-auricular point: just in front of the upper end of the tragus, on the root of the cheekbone",
    "rpa": "the right pre-auricular point: just in front of the upper end of the tragus, on the root of the cheekbone",
}
CONVENTIONS = {
    "jurcak2007": LandmarkConvention(
        "jurcak2007", JURCAK_MNI, "at-prior", _TOUCH_PA,
        "Jurcak et al. 2007 (NeuroImage 34:1600) UI 10-10 fiducials on the MNI152 head, pre-auricular points "
        "after Okamoto et al. 2004 (SimNIBS 4 table EEG10-10_UI_Jurak_2007.csv)"),
    "spm": LandmarkConvention(
        "spm", SPM_MNI, "at-prior",
        dict(_TOUCH_PA, lpa="the left ear point at the tragus, as SPM's template places it (lower than the pre-auricular point)",
             rpa="the right ear point at the tragus, as SPM's template places it (lower than the pre-auricular point)"),
        "SPM12's template fiducials (spm_eeg_inv_mesh: nas 1,85,-41; lpa -83,-20,-65; rpa 83,-20,-65); inion Jurcak 2007 Iz"),
    "mne": LandmarkConvention(
        "mne", {k: tuple(mni152_from_mni305(v)) for k, v in FSAVERAGE_FIDUCIALS_MNI305.items()}, "most-posterior",
        dict(_TOUCH_PA, inion="the most posterior point of the back of the head on the midline"),
        "MNE's fsaverage fiducials (fsaverage-fiducials.fif, MNI305 -> MNI152 by FreeSurfer's matrix), as "
        "mne.coreg.get_mni_fiducials estimates them; inion: the most posterior midline skin point"),
}
ALIASES = {"10-20": "jurcak2007", "10-10": "jurcak2007", "preauricular": "jurcak2007", "jurcak": "jurcak2007",
           "spm12": "spm", "fsaverage": "mne", "neuromag": "mne"}
DEFAULT_CONVENTION = "jurcak2007"


class ConventionError(ValueError):
    """An unknown landmark convention."""


def convention(name: str | None) -> LandmarkConvention:
    key = (name or DEFAULT_CONVENTION).strip().lower()
    key = ALIASES.get(key, key)
    if key not in CONVENTIONS:
        raise ConventionError(f"unknown landmark convention {name!r}: use one of {', '.join(names())}")
    return CONVENTIONS[key]


def names() -> list[str]:
    return list(CONVENTIONS) + list(ALIASES)


def method_text(conv: LandmarkConvention) -> str:
    return (f"landmark convention {conv.name}: {conv.source}. Carried onto this head through its MNI mapping and "
            "snapped to its skin in the mapping's affine MNI frame (planning.subject.landmark_conventions.place_landmarks): "
            "nasion to the notch of the midline profile within 8 mm in z of the carried point, inion "
            + ("to the posterior midline skin at the carried point's height" if conv.inion == "at-prior"
               else "to the most posterior midline skin within 12 mm in z of the carried point")
            + ", lpa/rpa by a lateral ray at the carried point's y, z, vertex the skin above its prior.")


def place_landmarks(skin: trimesh.Trimesh, conv: LandmarkConvention, mni_to_image=None,
                    mni_from_image: np.ndarray | None = None, vertex_mni=None) -> dict[str, np.ndarray]:
    """nasion, inion, lpa, rpa (and vertex) of `conv` on `skin` (image mm).

    mni_to_image: MNI152 mm -> image mm (N, 3) (None: the image is MNI); mni_from_image: the
    mapping's affine part (4x4), the frame the snapping is done in.  vertex_mni: a prior for the
    vertex (else the highest skin point of the affine frame).
    """
    names_ = list(conv.mni) + (["vertex"] if vertex_mni is not None else [])
    pts = np.array([conv.mni[k] for k in conv.mni] + ([vertex_mni] if vertex_mni is not None else []), float)
    carried = pts if mni_to_image is None else np.asarray(mni_to_image(pts), float)
    M = np.eye(4) if mni_from_image is None else np.asarray(mni_from_image, float)
    priors = {k: M[:3, :3] @ p + M[:3, 3] for k, p in zip(names_, carried)}
    skin_mni = skin.copy()
    skin_mni.apply_transform(M)
    found = find_landmarks(skin_mni, priors=priors, inion_rule=conv.inion)
    inv = np.linalg.inv(M)
    return {k: inv[:3, :3] @ p + inv[:3, 3] for k, p in found.items()}


def subject_landmarks(subject, name: str) -> dict[str, np.ndarray]:
    """The subject's landmarks under convention `name`, placed on its skin through its MNI mapping."""
    conv = convention(name)
    warp = subject.warp
    if warp is None and subject.manifest.mni_from_image is None and subject.manifest.source is not None:
        # a subject built from a scan without the MNI registration (--skin-only): its image is
        # the scanner's, and MNI points placed there would land anywhere
        raise ConventionError(f"subject {subject.name} has no MNI registration (built with --skin-only?): "
                              "rebuild it without --skin-only, or give its landmarks in a file (--landmarks)")
    vertex = subject.landmarks.get("vertex")
    vertex_mni = subject.image_to_mni(vertex) if vertex is not None else None
    M = subject.mni_from_image if warp is None else warp.mni_from_image()
    return place_landmarks(subject.skin, conv, subject.mni_to_image, M, vertex_mni)


def with_convention(subject, name: str | None):
    """The subject with its landmarks under convention `name` (itself when it already follows it or name is None)."""
    if name is None:
        return subject
    conv = convention(name)
    if subject.manifest.landmark_convention == conv.name:
        return subject
    lm = subject_landmarks(subject, conv.name)
    subject.manifest.landmarks.update({k: [float(x) for x in v] for k, v in lm.items()})
    subject.manifest.landmark_convention = conv.name
    subject.manifest.landmark_method = method_text(conv)
    subject.derived.clear()  # 10-10 positions and the like were made on the old landmarks
    return subject
