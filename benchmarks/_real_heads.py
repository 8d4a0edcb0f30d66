"""Heads with known truth for the hair/diagnosis benchmarks and tests (issue 19).

- colin27: the built-in subject's skin and landmarks; brain points = every 200th vertex of
  its FreeSurfer cortex.
- IXI (real people, ../shared/reference/real_heads/ixi): the skin by planning.subject.skin_from_t1.extract_skin
  from stimnav.planning.subject.volume.load_volume (scanner space, RAS mm; the files' voxel order is PSR,
  the affine maps it); landmarks placed by benchmarks.landmark_transfer (colin27's
  carried over by a similarity ICP of the skins, the nasion snapped to the notch of the face's
  midline profile); brain points = skin vertices above the ear line (head frame z > 10 mm,
  behind the forehead), moved 20 mm inward along the skin normal (cortex lies 12-20 mm under
  the scalp), every 40th.

A trial: a random image_from_tracker (any rotation, translation ~500 mm), the digitisation
model's acquisition, and the nasion/LPA/RPA landmark fit (Arun) that the operator gets.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import trimesh

from stimnav.registration import frames
from stimnav.registration.digitisation import head_frame
from stimnav.registration.digitisation_model import DigitisationModel, digitise
from stimnav.registration.points import fit_points

LANDMARKS = ("nasion", "lpa", "rpa")


@dataclass(frozen=True)
class Head:
    name: str
    skin: trimesh.Trimesh
    landmarks: dict
    brain: np.ndarray  # (M, 3) image mm


@lru_cache(maxsize=1)
def colin27() -> Head:
    from stimnav.planning.subject.model import load_subject

    s = load_subject("colin27")
    return Head("colin27", s.skin, {k: np.asarray(v, float) for k, v in s.landmarks.items()},
                np.asarray(s.cortex.vertices)[::200])


@lru_cache(maxsize=4)
def ixi(path: str) -> Head:
    from stimnav.planning.subject.skin_from_t1 import extract_skin
    from stimnav.planning.subject.volume import load_volume
    from benchmarks.landmark_transfer import transfer_landmarks

    skin = extract_skin(load_volume(path))
    template = colin27()
    lm, _, _ = transfer_landmarks(template.skin, template.landmarks, skin)
    h = head_frame(lm)
    hv = frames.apply(h, skin.vertices)
    nas = frames.apply(h, lm["nasion"])
    sel = (hv[:, 2] > 10.0) & (hv[:, 1] < nas[1] - 25.0)
    brain = (skin.vertices[sel] - 20.0 * skin.vertex_normals[sel])[::40]
    return Head(Path(path).name.split("_")[0], skin, lm, brain)


def random_pose(rng) -> np.ndarray:
    return frames.make_pose(frames.axis_angle(rng.normal(size=3), rng.uniform(0, np.pi)), rng.normal(scale=500, size=3))


def trial(head: Head, model: DigitisationModel, seed: int):
    """(truth image_from_tracker, Digitisation, landmark fit image_from_tracker, touched landmarks)."""
    rng = np.random.default_rng(seed)
    truth = random_pose(rng)
    d = digitise(head.skin, head.landmarks, model, truth, rng)
    touched = {k: d.landmarks_tracker[k] for k in LANDMARKS}
    fit = fit_points({k: head.landmarks[k] for k in LANDMARKS}, touched).a_from_b
    return truth, d, fit, touched


def tre(truth: np.ndarray, estimate: np.ndarray, brain: np.ndarray) -> np.ndarray:
    """Per brain point |estimate(p) - truth(p)| (mm), p a tracker point over the brain point."""
    return np.linalg.norm(frames.apply(estimate @ frames.invert(truth), brain) - brain, axis=1)
