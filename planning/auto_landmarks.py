"""Landmarks of a new subject, found on its own skin in scanner space.

The template's (Colin 27's) landmarks are carried onto the subject through the nonlinear
registration (planning.mni); they are the priors. The subject's skin is then put into the
registration's affine MNI frame (midline at x = 0, RAS axes), each landmark is placed there by
its definition in planning.landmarks.find_landmarks, and the result is mapped back. An affine
maps points on the skin's faces to points on its faces, so the landmarks lie on the skin in
image mm whatever the head's position in the scanner.
"""

from __future__ import annotations

import numpy as np
import trimesh

from stimnav.planning.landmarks import find_landmarks

METHOD = (
    "Found automatically (planning.auto_landmarks): Colin 27's landmarks carried onto this head by "
    "the ANTs registration (affine + SyN), then re-placed on this head's own skin in the "
    "registration's affine MNI frame by the definitions of planning.landmarks.find_landmarks "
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
