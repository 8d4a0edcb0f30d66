"""Named 4x4 rigid frames (`a_from_b` maps points in b into a) and hand-eye calibration.

The chain of a session: image_from_head = image_from_tracker @ tracker_from_head, and the
robot is placed by tracker_from_robot (from `calibrate_robot_tracker`).  `FrameSet` holds
such named transforms and returns any a_from_b they link.

The one home of the 4x4 / rotation helpers (`make_pose`, `invert`, `is_rigid`,
`rotation_angle`, `rx`/`ry`/`rz`, `exp_so3`, ...): registration/ is the lowest room and
imports nothing else of stimnav, so robots/ and planning/ import them from here (a downward
arrow in the dependency rule). Written on floats where the simulated room calls them per cycle.
"""

from __future__ import annotations

import math
import re
from collections import deque
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from stimnav.registration.errors import HandEyeError


def make_pose(R: np.ndarray | None = None, p=None) -> np.ndarray:
    """4x4 from a 3x3 rotation R and a translation p (mm)."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if p is not None:
        T[:3, 3] = p
    return T


def rx(a: float) -> np.ndarray:
    """3x3 rotation by a (rad) about x."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def ry(a: float) -> np.ndarray:
    """3x3 rotation by a (rad) about y."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rz(a: float) -> np.ndarray:
    """3x3 rotation by a (rad) about z."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def skew(w: np.ndarray) -> np.ndarray:
    """[w]x: skew(w) @ v = w x v."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def exp_so3(w) -> np.ndarray:
    """Rotation matrix of the rotation vector `w` (axis * angle, rad), Rodrigues' formula
    R = I + A [w]x + B [w]x^2 with A = sin(th)/th, B = (1 - cos(th))/th^2, written out on
    floats (the simulated room calls it per tracker frame and per head-motion sample)."""
    x, y, z = float(w[0]), float(w[1]), float(w[2])
    th2 = x * x + y * y + z * z
    if th2 < 1e-12:  # series: A = 1 - th^2/6, B = 1/2 - th^2/24
        A, B = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0
    else:
        th = math.sqrt(th2)
        A, B = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    c = 1.0 - B * th2
    return np.array([
        [c + B * x * x, B * x * y - A * z, B * x * z + A * y],
        [B * x * y + A * z, c + B * y * y, B * y * z - A * x],
        [B * x * z - A * y, B * y * z + A * x, c + B * z * z],
    ])


def exp_so3_many(w: np.ndarray, vectorised: bool = False) -> np.ndarray:
    """`exp_so3` of each row of an (n, 3) array: (n, 3, 3)."""
    w = np.asarray(w, float)
    if len(w) <= 8 and not vectorised:  # a few markers per frame: the float formula per row beats ~25 numpy calls
        return np.array([exp_so3(x) for x in w]).reshape(len(w), 3, 3)
    th2 = np.einsum("ij,ij->i", w, w)
    small = th2 < 1e-12
    th = np.sqrt(np.where(small, 1.0, th2))
    A = np.where(small, 1.0 - th2 / 6.0, np.sin(th) / th)
    B = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(th)) / np.where(small, 1.0, th2))
    x, y, z = w[:, 0], w[:, 1], w[:, 2]
    R = B[:, None, None] * (w[:, :, None] * w[:, None, :])
    R[:, 0, 1] -= A * z
    R[:, 1, 0] += A * z
    R[:, 0, 2] += A * y
    R[:, 2, 0] -= A * y
    R[:, 1, 2] -= A * x
    R[:, 2, 1] += A * x
    d = 1.0 - B * th2
    R[:, 0, 0] += d
    R[:, 1, 1] += d
    R[:, 2, 2] += d
    return R


def axis_angle(axis, angle_rad: float) -> np.ndarray:
    """3x3 rotation by angle_rad about axis (Rodrigues)."""
    k = np.asarray(axis, dtype=float)
    return exp_so3(k * (angle_rad / np.linalg.norm(k)))


def invert(a_from_b: np.ndarray) -> np.ndarray:
    """b_from_a of a rigid a_from_b (transpose the rotation; no general matrix inverse)."""
    Ti = np.empty((4, 4))
    Rt = a_from_b[:3, :3].T
    Ti[:3, :3] = Rt
    Ti[:3, 3] = Rt @ -a_from_b[:3, 3]
    Ti[3] = (0.0, 0.0, 0.0, 1.0)
    return Ti


def compose(*transforms: np.ndarray) -> np.ndarray:
    """compose(a_from_b, b_from_c, ...) = a_from_b @ b_from_c @ ... (left to right)."""
    out = np.eye(4)
    for t in transforms:
        out = out @ t
    return out


def apply(a_from_b: np.ndarray, points_b) -> np.ndarray:
    """Points (..., 3) in b mapped into a."""
    p = np.asarray(points_b, dtype=float)
    return p @ a_from_b[:3, :3].T + a_from_b[:3, 3]


def is_rigid(m, tol: float = 1e-6) -> bool:
    """A 4x4 with an orthonormal, right-handed rotation and a [0 0 0 1] last row."""
    m = np.asarray(m, dtype=float)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        return False
    r = m[:3, :3]
    return bool(np.allclose(r.T @ r, np.eye(3), atol=tol) and abs(np.linalg.det(r) - 1) < tol
                and np.allclose(m[3], [0, 0, 0, 1], atol=tol))


def rotation_angle(r: np.ndarray) -> float:
    """Rotation angle (rad) of a 3x3 rotation, accurate near 0 and pi."""
    # atan2 of |axis part| and trace part avoids arccos' loss of precision near 0; on
    # floats, since the simulated room calls it per cycle.
    vx, vy, vz = r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]
    s = 0.5 * math.sqrt(float(vx * vx + vy * vy + vz * vz))
    c = 0.5 * (float(r[0, 0] + r[1, 1] + r[2, 2]) - 1.0)
    return math.atan2(s, c)


def pose_difference(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(translation distance in mm, rotation angle in rad) between two poses of one frame
    expressed in the same parent frame (top three rows used: 3x4 or 4x4). The angle of
    Ra^T Rb as `rotation_angle` takes it, written out on floats: the safety supervisor
    calls this per head frame."""
    (a0, a1, a2, ax), (a3, a4, a5, ay), (a6, a7, a8, az) = np.asarray(a, dtype=float)[:3].tolist()
    (b0, b1, b2, bx), (b3, b4, b5, by), (b6, b7, b8, bz) = np.asarray(b, dtype=float)[:3].tolist()
    dx, dy, dz = ax - bx, ay - by, az - bz
    # M = Ra^T Rb: its trace and antisymmetric part
    tr = (a0 * b0 + a3 * b3 + a6 * b6) + (a1 * b1 + a4 * b4 + a7 * b7) + (a2 * b2 + a5 * b5 + a8 * b8)
    vx = (a2 * b1 + a5 * b4 + a8 * b7) - (a1 * b2 + a4 * b5 + a7 * b8)
    vy = (a0 * b2 + a3 * b5 + a6 * b8) - (a2 * b0 + a5 * b3 + a8 * b6)
    vz = (a1 * b0 + a4 * b3 + a7 * b6) - (a0 * b1 + a3 * b4 + a6 * b7)
    angle = math.atan2(0.5 * math.sqrt(vx * vx + vy * vy + vz * vz), 0.5 * (tr - 1.0))
    return math.sqrt(dx * dx + dy * dy + dz * dz), angle


def rotation_between(t1: np.ndarray, t2: np.ndarray) -> float:
    """Angle (rad) of the rotation taking t1's orientation to t2's (same frames a_from_b)."""
    return rotation_angle(t1[:3, :3].T @ t2[:3, :3])


def translation_between(t1: np.ndarray, t2: np.ndarray) -> float:
    """|t2 - t1| of the translation columns (mm): how far the origin of b lands apart in a.

    This (with `rotation_between`) is how Localite quotes its surface-registration step:
    for tests/data/localite_registration_reference.json, the landmark-only
    image_from_tracker and Localite's final image_from_tracker differ by 34.5 deg and
    84.1 mm, its reported figures.  The tracker origin is far from the head, so prefer
    `displacement_at` head points (there: 5-23 mm at the landmarks) to judge a change.
    """
    return float(np.linalg.norm(t2[:3, 3] - t1[:3, 3]))


def displacement_at(t1: np.ndarray, t2: np.ndarray, points_b) -> np.ndarray:
    """How far points of b land apart in a under t1 and t2 (mm); origin-independent."""
    return np.linalg.norm(apply(t2, points_b) - apply(t1, points_b), axis=-1)


_NAME = re.compile(r"^([a-z][a-z0-9]*)_from_([a-z][a-z0-9]*)$")


def parse_name(name: str) -> tuple[str, str]:
    """'image_from_tracker' -> ('image', 'tracker')."""
    m = _NAME.match(name)
    if not m or m.group(1) == m.group(2):
        raise ValueError(f"frame name {name!r} must read a_from_b with two different frames, e.g. image_from_tracker")
    return m.group(1), m.group(2)


class FrameSet:
    """Named rigid transforms; any a_from_b reachable through them, composed and inverted.

    FrameSet({"image_from_head": ih, "tracker_from_head": th, "tracker_from_robot": tr})
    .get("image_from_robot") is ih @ invert(th) @ tr.
    """

    def __init__(self, transforms: Mapping[str, np.ndarray] | None = None):
        self._edges: dict[str, dict[str, np.ndarray]] = {}
        for name, m in (transforms or {}).items():
            self.set(name, m)

    def set(self, name: str, a_from_b) -> None:
        a, b = parse_name(name)
        m = np.asarray(a_from_b, dtype=float)
        if not is_rigid(m, 1e-6):
            raise ValueError(f"{name} is not a rigid 4x4 transform (orthonormal rotation, last row 0 0 0 1)")
        self._edges.setdefault(a, {})[b] = m
        self._edges.setdefault(b, {})[a] = invert(m)

    @property
    def frames(self) -> list[str]:
        return sorted(self._edges)

    def get(self, name: str) -> np.ndarray:
        """a_from_b by the shortest chain of known transforms."""
        a, b = parse_name(name)
        for f in (a, b):
            if f not in self._edges:
                raise ValueError(f"no transform involves frame {f!r} (known: {', '.join(self.frames) or 'none'})")
        came = {b: None}
        todo = deque([b])
        while todo:  # breadth-first from b; edges[x][y] = x_from_y
            y = todo.popleft()
            for x in self._edges[y]:
                if x not in came:
                    came[x] = y
                    todo.append(x)
        if a not in came:
            raise ValueError(f"{name}: no chain of known transforms links {b} to {a}")
        out, x = np.eye(4), a
        while came[x] is not None:
            out = out @ self._edges[x][came[x]]
            x = came[x]
        return out


@dataclass(frozen=True)
class HandEyeResult:
    tracker_from_robot: np.ndarray
    flange_from_marker: np.ndarray
    rotation_rms_deg: float  # RMS angle of the residual pose error over the pairs
    translation_rms_mm: float  # RMS position error of the marker over the pairs


def calibrate_robot_tracker(robot_from_flange, tracker_from_marker) -> HandEyeResult:
    """Solve tracker_from_robot @ robot_from_flange_i @ flange_from_marker = tracker_from_marker_i.

    The robot-world/hand-eye problem A_i X = Y B_i with A = robot_from_flange,
    X = flange_from_marker, Y = robot_from_tracker, B = tracker_from_marker, by Shah 2013
    (J. Mech. Robot. 5:031007): rotations from the null vector of the stacked Kronecker
    system (I (x) R_A) vec R_X - (R_B^T (x) I) vec R_Y = 0, each projected onto SO(3); then
    translations by linear least squares R_A t_X - t_Y = R_Y t_B - t_A.
    Needs >= 3 pose pairs whose relative motions rotate about >= 2 distinct axes.
    """
    a = np.asarray(robot_from_flange, dtype=float)
    b = np.asarray(tracker_from_marker, dtype=float)
    if a.ndim != 3 or a.shape[1:] != (4, 4) or a.shape != b.shape:
        raise HandEyeError(
            f"need matching stacks of 4x4 poses, got {a.shape} robot and {b.shape} tracker poses")
    n = a.shape[0]
    if n < 3:
        raise HandEyeError(f"{n} pose pair(s): hand-eye calibration needs at least 3, rotating about 2 axes")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise HandEyeError("NaN or infinite value in the calibration poses")
    bad = [i for i in range(n) if not (is_rigid(a[i], 1e-4) and is_rigid(b[i], 1e-4))]
    if bad:
        raise HandEyeError(f"pose pair(s) {bad} are not rigid transforms: check units and ordering")
    _check_rotation_axes(a)

    ra, rb = a[:, :3, :3], b[:, :3, :3]
    eye = np.eye(3)
    # vec() is column-major: vec(A X) = (I (x) A) vec(X), vec(Y B) = (B^T (x) I) vec(Y).
    k = np.concatenate([np.hstack([np.kron(eye, ra[i]), -np.kron(rb[i].T, eye)]) for i in range(n)])
    _, sv, vt = np.linalg.svd(k)
    v = vt[-1]
    r_x = _nearest_rotation(v[:9].reshape(3, 3, order="F"))
    r_y = _nearest_rotation(v[9:].reshape(3, 3, order="F"))
    if np.linalg.det(v[:9].reshape(3, 3, order="F")) < 0:  # the null vector's sign is arbitrary
        r_x = _nearest_rotation(-v[:9].reshape(3, 3, order="F"))
        r_y = _nearest_rotation(-v[9:].reshape(3, 3, order="F"))

    lhs = np.concatenate([np.hstack([ra[i], -eye]) for i in range(n)])
    rhs = np.concatenate([r_y @ b[i, :3, 3] - a[i, :3, 3] for i in range(n)])
    sol, *_ = np.linalg.lstsq(lhs, rhs, rcond=None)
    x = make_pose(r_x, sol[:3])
    y = make_pose(r_y, sol[3:])

    tracker_from_robot = invert(y)
    pred = tracker_from_robot @ a @ x
    ang = [rotation_between(pred[i], b[i]) for i in range(n)]
    pos = np.linalg.norm(pred[:, :3, 3] - b[:, :3, 3], axis=1)
    return HandEyeResult(
        tracker_from_robot=tracker_from_robot,
        flange_from_marker=x,
        rotation_rms_deg=float(np.degrees(np.sqrt(np.mean(np.square(ang))))),
        translation_rms_mm=float(np.sqrt(np.mean(pos**2))),
    )


def _nearest_rotation(m: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def _check_rotation_axes(a: np.ndarray, min_angle_deg: float = 2.0) -> None:
    """The relative robot motions must rotate about at least two non-parallel axes."""
    axes = []
    for i in range(1, a.shape[0]):
        r = a[0, :3, :3].T @ a[i, :3, :3]
        if np.degrees(rotation_angle(r)) < min_angle_deg:
            continue
        w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
        if np.linalg.norm(w) < 1e-9:  # rotation by ~180 deg: axis from R + I
            w = np.linalg.eigh(r + r.T)[1][:, -1]
        axes.append(w / np.linalg.norm(w))
    for i in range(len(axes)):
        for j in range(i + 1, len(axes)):
            if np.degrees(np.arccos(min(1.0, abs(axes[i] @ axes[j])))) > min_angle_deg:
                return
    raise HandEyeError(
        "the robot poses rotate about fewer than two distinct axes (or by < 2 deg): "
        "add poses that tilt the flange about different axes")
