"""The head-shape similarity fit that starts a new subject's registration, against a known
transform of a real head's skin."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from stimnav.planning.subject.model import load_subject
from stimnav.registration.frames import rotation_angle
from stimnav.planning.subject.skin_fit import fit_skin_similarity


def _similarity(euler_deg, scale, t) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = scale * Rotation.from_euler("xyz", euler_deg, degrees=True).as_matrix()
    m[:3, 3] = t
    return m


@pytest.mark.parametrize("euler_deg", [(25, 4, -8), pytest.param((-18, -10, 6), marks=pytest.mark.slow),
                                       pytest.param((5, 30, 0), marks=pytest.mark.slow)])
def test_skin_fit_recovers_a_pitched_scaled_head(euler_deg):
    """Colin 27's skin moved as a head lies in a scanner (pitched up to 25 deg, turned, 5 % smaller):
    the fit finds that transform, wherever it starts from."""
    colin = load_subject("colin27")
    truth = _similarity(euler_deg, 0.95, [8.0, -25.0, 40.0])
    moved = colin.skin.copy()
    moved.apply_transform(truth)
    m, rms = fit_skin_similarity(colin.skin, moved)
    scale = np.cbrt(np.linalg.det(m[:3, :3]))
    assert abs(scale - 0.95) < 0.005, scale
    assert np.degrees(rotation_angle(m[:3, :3] / scale @ (truth[:3, :3] / 0.95).T)) < 1.0
    lm = np.array(list(colin.landmarks.values()))
    err = np.linalg.norm((lm @ m[:3, :3].T + m[:3, 3]) - (lm @ truth[:3, :3].T + truth[:3, 3]), axis=1)
    assert err.max() < 1.5, err
    assert rms < 1.0
