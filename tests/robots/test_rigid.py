import math

import numpy as np
import pytest

from stimnav.registration.frames import exp_so3, invert, is_rigid, make_pose, pose_difference, rotation_angle

from stimnav.robots.rigid import log_so3


def rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_exp_matches_a_known_rotation():
    assert np.allclose(exp_so3([0.0, 0.0, math.pi / 2]), rz(math.pi / 2), atol=1e-15)
    assert np.allclose(exp_so3([0.0, 0.0, 0.0]), np.eye(3))
    assert np.allclose(exp_so3([0.0, 0.0, 1e-8]), rz(1e-8), atol=1e-16)


@pytest.mark.parametrize("scale", [1e-9, 1e-4, 0.5, 2.0, math.pi - 1e-7])
def test_log_inverts_exp(scale):
    rng = np.random.default_rng(1)
    for _ in range(50):
        u = rng.normal(size=3)
        w = scale * u / np.linalg.norm(u)
        R = exp_so3(w)
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.linalg.det(R) == pytest.approx(1.0)
        assert np.allclose(log_so3(R), w, atol=1e-6 if scale > 3 else 1e-10)
        assert rotation_angle(R) == pytest.approx(scale, abs=1e-7)


def test_pose_helpers():
    T = make_pose(exp_so3([0.3, -0.2, 0.1]), [1.0, 2.0, 3.0])
    assert np.allclose(invert(T) @ T, np.eye(4))
    assert is_rigid(T) and not is_rigid(np.diag([2.0, 1.0, 1.0, 1.0])) and not is_rigid(np.full((4, 4), np.nan))
    U = make_pose(T[:3, :3] @ rz(0.1), T[:3, 3] + [3.0, 4.0, 0.0])
    d, a = pose_difference(U, T)
    assert d == pytest.approx(5.0) and a == pytest.approx(0.1)


def test_exp_many_matches_exp():
    from stimnav.registration.frames import exp_so3_many

    rng = np.random.default_rng(2)
    w = rng.normal(size=(20, 3)) * rng.choice([1e-9, 1e-3, 1.0, 3.0], size=(20, 1))
    R = exp_so3_many(w)
    for i in range(20):
        assert np.allclose(R[i], exp_so3(w[i]), atol=1e-14)
