"""zorn2012: the TMS robot of Zorn et al. 2012 (Sec. IV)."""

from __future__ import annotations

import io
import math

import numpy as np
import pinocchio as pin
import pytest

from stimnav.robots.models.base import IKStatus, pose_from_point_axis
from stimnav.registration.frames import ry, rz
from stimnav.robots.models.zorn2012 import Zorn2012, _R_WRIST0
from tests.robots.models.test_najafi2009 import finite_difference_jacobian

RNG_SEED = 20120601


@pytest.fixture(scope="module")
def robot():
    return Zorn2012()


def random_q(robot, rng, j3=None):
    q = rng.uniform(robot.lower, robot.upper)
    if j3 is not None:
        q[2] = j3
    return q


def rotz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def cap_poses(rng, n, el_min_deg=0.0, tilt_deg=0.0):
    """Coil poses over the upper head: centre 80-105 mm from the arm centre (Colin27's scalp
    is 78-103 mm from its centre), normal toward the centre (tilted by up to tilt_deg), random
    self-rotation."""
    out = []
    while len(out) < n:
        v = rng.normal(size=3)
        v /= np.linalg.norm(v)
        if math.degrees(math.asin(v[2])) < el_min_deg:
            continue
        T = pose_from_point_axis(rng.uniform(80, 105) * v, -v)
        if tilt_deg:
            axis = np.cross(-v, rng.normal(size=3))
            axis /= np.linalg.norm(axis)
            T[:3, :3] = pin.exp3(axis * math.radians(rng.uniform(0, tilt_deg))) @ T[:3, :3]
        T[:3, :3] = T[:3, :3] @ rotz(rng.uniform(-math.pi, math.pi))
        out.append(T)
    return out


def test_fk_matches_the_closed_form_geometry(robot):
    """Pinocchio's chain equals the documented formulas: coil centre at (rho0 - J4) along
    Ry(J1) Rz(J2) Ry(J3) (-x); orientation R_arm R_wrist0 Rx(J5) Ry(J6) Rz(J7)."""
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(200):
        q = random_q(robot, rng)
        F3 = ry(q[0]) @ rz(q[1]) @ ry(q[2])
        R = F3 @ _R_WRIST0 @ pin.rpy.rpyToMatrix(q[4], 0, 0) @ pin.rpy.rpyToMatrix(0, q[5], 0) @ rotz(q[6])
        T = robot.fk(q)
        np.testing.assert_allclose(T[:3, 3], -(robot.rho0 - q[3]) * F3[:, 0], atol=1e-10)
        np.testing.assert_allclose(T[:3, :3], R, atol=1e-12)


def test_arm_axes_meet_at_the_arm_centre_and_arcs_are_90_deg(robot):
    rng = np.random.default_rng(RNG_SEED + 1)
    for _ in range(50):
        q = random_q(robot, rng)
        pin.forwardKinematics(robot.model, robot.data, q)
        axes = []
        for name, local in (("J1", [0, 1, 0]), ("J2", [0, 0, 1]), ("J3", [0, 1, 0])):
            M = robot.data.oMi[robot.model.getJointId(name)]
            np.testing.assert_allclose(M.translation, 0, atol=1e-12)  # through the centre
            axes.append(M.rotation @ np.array(local, float))
        line = robot.coil_centre_direction(q)
        for a, b in ((axes[0], axes[1]), (axes[1], axes[2]), (axes[2], line)):
            assert abs(a @ b) < 1e-12  # consecutive axes 90 deg apart


def test_first_joint_axis_is_horizontal_in_the_sagittal_plane_behind_the_head(robot):
    M = robot.fk_links(robot.home())["link1"]
    assert np.allclose(M[:3, :3] @ [0, 1, 0], [0, 1, 0])  # the antero-posterior line
    # the J1 guide (base visual) is behind the head: every base visual has y < 0
    import yourdfpy

    u = yourdfpy.URDF.load(io.StringIO(robot.urdf()))
    for v in u.link_map["base"].visuals:
        assert v.origin[1, 3] < -robot.arc_radii[0]


@pytest.mark.parametrize("joint", [4, 5])
def test_wrist_j5_j6_alone_leave_the_coil_centre_fixed(robot, joint):
    rng = np.random.default_rng(RNG_SEED + joint)
    for _ in range(100):
        q = random_q(robot, rng)
        if joint == 4:
            q[5] = 0.0  # so that J5's axis is normal to the coil normal
        p0 = robot.fk(q)[:3, 3]
        normals = []
        for v in np.linspace(robot.lower[joint], robot.upper[joint], 7):
            q2 = q.copy()
            q2[joint] = v
            T = robot.fk(q2)
            np.testing.assert_allclose(T[:3, 3], p0, atol=1e-10)
            normals.append(T[:3, 2])
        # ... while it does tilt the coil normal, by the angle swept (its axis is normal to z)
        swept = robot.upper[joint] - robot.lower[joint]
        assert math.isclose(normals[0] @ normals[-1], math.cos(swept), abs_tol=1e-12)


def test_j7_turns_the_coil_about_its_normal(robot):
    rng = np.random.default_rng(RNG_SEED + 7)
    q = random_q(robot, rng)
    T0 = robot.fk(q)
    q[6] += 0.7
    T1 = robot.fk(q)
    np.testing.assert_allclose(T1[:3, 3], T0[:3, 3], atol=1e-10)
    np.testing.assert_allclose(T1[:3, 2], T0[:3, 2], atol=1e-12)
    assert math.isclose(T0[:3, 0] @ T1[:3, 0], math.cos(0.7), abs_tol=1e-12)


def test_j4_alone_moves_the_coil_centre_along_the_line_to_the_arm_centre(robot):
    rng = np.random.default_rng(RNG_SEED + 4)
    for _ in range(100):
        q = random_q(robot, rng)
        q[4] = q[5] = 0.0
        p = robot.fk(q)[:3, 3]
        for d in (0.0, 20.0, 55.0, 80.0):
            q2 = q.copy()
            q2[3] = d
            T = robot.fk(q2)
            p2 = T[:3, 3]
            assert np.linalg.norm(np.cross(p2, p)) < 1e-9 * np.linalg.norm(p) ** 2  # on the same line
            assert math.isclose(np.linalg.norm(p2), robot.rho0 - d, abs_tol=1e-9)
            # with the wrist at zero the coil normal points at the arm centre
            np.testing.assert_allclose(T[:3, 2], -p2 / np.linalg.norm(p2), atol=1e-12)


def test_ik_round_trip_1000_random_reachable_poses_fixed_j3(robot):
    rng = np.random.default_rng(RNG_SEED + 10)
    worst_p = worst_r = 0.0
    n = 0
    while n < 1000:
        q = random_q(robot, rng, robot.j3_fixed)
        if abs(math.cos(q[1])) < 0.01:  # skip the singular J2 = +-90 deg band
            continue
        T = robot.fk(q)
        res = robot.ik(T)
        assert res.ok, res.message
        assert res.q[2] == robot.j3_fixed
        assert robot.within_limits(res.q)
        T2 = robot.fk(res.q)
        worst_p = max(worst_p, np.abs(T2[:3, 3] - T[:3, 3]).max())
        worst_r = max(worst_r, np.abs(T2[:3, :3] - T[:3, :3]).max())
        # the generating joints are among the solutions returned
        assert any(np.allclose(s, q, atol=1e-7) for s in res.solutions)
        n += 1
    print(f"fixed-J3 round trip: position {worst_p:.2g} mm, rotation {worst_r:.2g}")
    assert worst_p < 1e-9 and worst_r < 1e-10


@pytest.mark.slow
def test_ik_round_trip_300_random_reachable_poses_null_space(robot):
    rng = np.random.default_rng(RNG_SEED + 11)
    worst = 0.0
    n = 0
    while n < 300:
        q = random_q(robot, rng)
        if abs(math.cos(q[1])) < 0.01:
            continue
        T = robot.fk(q)
        res = robot.ik(T, near=q, redundancy="null_space")
        assert res.ok, res.message
        assert robot.within_limits(res.q)
        worst = max(worst, np.abs(robot.fk(res.q) - T).max())
        n += 1
    assert worst < 1e-9


def test_null_space_resolution_is_a_limit_cost_optimum_on_the_self_motion(robot):
    """The returned joints minimise H along the self-motion: no J3 nearby does better, and
    H is no worse than at the fixed-J3 solution (unless J3 sits on a limit)."""
    rng = np.random.default_rng(RNG_SEED + 12)
    for T in cap_poses(rng, 40, el_min_deg=10):
        res = robot.ik(T, redundancy="null_space")
        assert res.ok, res.message
        H = robot.limit_cost(res.q)
        for dq3 in (-0.02, 0.02):
            q3 = res.q[2] + dq3
            if not robot.lower[2] <= q3 <= robot.upper[2]:
                continue
            alt = robot._best_fixed(T, q3, res.q)
            if alt is not None:
                assert robot.limit_cost(alt) >= H - 1e-9
        fixed = robot.ik(T)
        if fixed.ok:
            assert H <= robot.limit_cost(fixed.q) + 1e-9 or res.q[2] in (robot.lower[2], robot.upper[2])


@pytest.mark.slow
def test_treatment_area_reachability(robot):
    """Coil poses over the upper head (elevation >= 0 deg from the head centre): all are
    reachable once J3 may vary; one J3 per plan (the prototype) covers most of the cap."""
    rng = np.random.default_rng(RNG_SEED + 13)
    poses = cap_poses(rng, 200, el_min_deg=0.0, tilt_deg=20.0)
    ns = [robot.ik(T, redundancy="null_space") for T in poses]
    frac_ns = np.mean([r.ok for r in ns])
    for T, r in zip(poses, ns):
        if r.ok:
            np.testing.assert_allclose(robot.fk(r.q), T, atol=1e-9)
    choice = robot.choose_j3(poses, step_deg=5.0)
    print(f"reachable: null-space {frac_ns:.3f}, one J3 ({math.degrees(choice.j3):.0f} deg) {choice.fraction:.3f}")
    assert frac_ns >= 0.99
    assert choice.fraction >= 0.8
    # a plan over one region (a 25 deg patch around C3, left motor cortex) is fully served by one J3
    c3 = np.array([-0.6, 0.0, 0.8])
    patch = [T for T in cap_poses(rng, 400, el_min_deg=0.0) if -T[:3, 2] @ c3 > math.cos(math.radians(25))]
    robot2 = Zorn2012()
    choice = robot2.choose_j3(patch, apply=True)
    assert choice.fraction == 1.0 and choice.margin > 0.05
    assert robot2.j3_fixed == choice.j3
    assert all(robot2.ik(T).ok for T in patch)


def test_choose_j3_prefers_the_value_farthest_from_limits(robot):
    rng = np.random.default_rng(RNG_SEED + 14)
    poses = cap_poses(rng, 30, el_min_deg=40.0)
    choice = robot.choose_j3(poses, step_deg=1.0)
    assert choice.fraction == 1.0
    # no other J3 on a fine grid keeps every pose farther from the limits
    for q3 in np.radians(np.arange(-75, 76, 3)):
        worst = min(
            (robot._margin(s) if (s := robot._best_fixed(T, float(q3), None)) is not None else -1.0)
            for T in poses
        )
        assert worst <= choice.margin + 1e-9


def test_jacobian_matches_finite_differences(robot):
    rng = np.random.default_rng(RNG_SEED + 15)
    eps = 1e-6
    for _ in range(100):
        q = random_q(robot, rng)
        q = np.clip(q, robot.lower + 2 * eps, robot.upper - 2 * eps)
        J = robot.jacobian(q)
        assert J.shape == (6, 7)
        np.testing.assert_allclose(J, finite_difference_jacobian(robot, q, eps), atol=1e-6 * max(1.0, np.abs(J).max()))


def test_unreachable_requests_say_why(robot):
    q = robot.home()
    T = robot.fk(q)
    # beyond the J4 stroke: out of reach
    far = T.copy()
    far[:3, 3] *= 1.2
    res = robot.ik(far)
    assert res.status is IKStatus.OUT_OF_REACH and "stroke" in res.message
    res = robot.ik(far, redundancy="null_space")
    assert res.status is IKStatus.OUT_OF_REACH
    # a coil tilted 60 deg from the radial direction: the wrist's +-40 deg limits
    tilted = T.copy()
    tilted[:3, :3] = T[:3, :3] @ pin.rpy.rpyToMatrix(math.radians(60), 0, 0)
    res = robot.ik(tilted)
    assert res.status is IKStatus.JOINT_LIMIT and "J5" in res.message
    # a pose far in front (forehead, low) with J3 held at 60 deg: the fixed J3 cannot reach it
    r60 = Zorn2012(j3_deg=60.0)
    v = np.array([0.0, math.cos(math.radians(15)), math.sin(math.radians(15))])
    front = pose_from_point_axis(95 * v, -v)
    res = r60.ik(front)
    assert res.status is IKStatus.JOINT_LIMIT and "J3" in res.message
    assert r60.ik(front, redundancy="null_space").ok


def test_singular_configuration_is_reported(robot):
    q = np.array([0.3, math.pi / 2, robot.j3_fixed, 30.0, 0.1, -0.1, 0.5])
    res = robot.ik(robot.fk(q))
    assert res.status is IKStatus.SINGULAR and "singular" in res.message


def test_joint_limits_and_bad_input(robot):
    assert not robot.within_limits(np.r_[robot.upper[:3], 90.0, 0, 0, 0])  # J4 beyond 80 mm
    assert robot.joints[3].max_speed == 6.0 and robot.joints[3].lower == 0 and robot.joints[3].upper == 80
    with pytest.raises(ValueError, match="7 joints"):
        robot.fk(np.zeros(6))
    with pytest.raises(ValueError, match="NaN"):
        robot.ik(np.full((4, 4), np.nan))
    with pytest.raises(ValueError, match="rotation"):
        robot.ik(np.diag([2.0, 1, 1, 1]))
    with pytest.raises(ValueError, match="J3"):
        robot.set_j3(math.radians(80))
    for s in robot.ik(robot.fk(robot.home())).solutions:
        assert robot.within_limits(s)


def test_the_arm_cannot_reach_the_head(robot):
    """Every link except the wrist and coil stays outside a 150 mm sphere around the arm
    centre (Colin27's scalp is within 103 mm): only the coil approaches the head, along J4."""
    import yourdfpy

    u = yourdfpy.URDF.load(io.StringIO(robot.urdf()))
    rng = np.random.default_rng(RNG_SEED + 16)
    for _ in range(20):
        q = random_q(robot, rng)
        links = robot.fk_links(q)
        for name in ("link1", "link2", "link3"):
            for v in u.link_map[name].visuals:
                centre = (links[name] @ v.origin)[:3, 3]
                assert np.linalg.norm(centre) > 150.0


def test_urdf_loads_in_yourdfpy_and_moves_with_the_joints(robot):
    import yourdfpy

    u = yourdfpy.URDF.load(io.StringIO(robot.urdf()))
    assert set(u.actuated_joint_names) == {j.name for j in robot.joints}
    rng = np.random.default_rng(RNG_SEED + 17)
    for _ in range(20):
        q = random_q(robot, rng)
        u.update_cfg(robot.urdf_configuration(q))
        links = robot.fk_links(q)
        for name, M in links.items():
            np.testing.assert_allclose(u.get_transform(name, "base"), M, atol=1e-9)
        np.testing.assert_allclose(u.get_transform("coil", "base"), robot.fk(q), atol=1e-9)


def test_default_placement_is_colin27_head_centre(robot):
    np.testing.assert_allclose(robot.head_from_robot[:3, 3], [0, -18, 18])
    np.testing.assert_allclose(robot.head_from_robot[:3, :3], np.eye(3))
    assert robot.params["arc1_deg"] == robot.params["arc2_deg"] == robot.params["arc3_deg"] == 90.0


def test_j4_stroke_covers_the_colin27_scalp_from_the_default_arm_centre(robot):
    """Colin27's scalp above the horizontal through the default centre lies within the coil
    centre's reach [rho0 - 80, rho0] mm, with room to retract."""
    from pathlib import Path

    import nibabel as nib

    path = Path(__file__).resolve().parents[3] / "assets/source/colin27/scalp_2562.surf.gii"
    g = nib.load(str(path))
    v = next(a.data for a in g.darrays if a.data.dtype.kind == "f").astype(float)
    d = v - robot.head_from_robot[:3, 3]
    r = np.linalg.norm(d, axis=1)[d[:, 2] > 0]
    assert robot.rho0 - robot.stroke < r.min() and r.max() < robot.rho0 - 30.0
    # and the centre is central: the scalp radius varies by less than +-15 mm around it
    assert r.max() - r.min() < 30.0


def test_null_space_follows_a_path_continuously(robot):
    """Seeded with the previous solution, the continuous resolution moves every joint a
    little per step along a coil path over the vertex (C3 -> Cz -> C4), J3 included."""
    prev = None
    path = []
    for t in np.linspace(-1.0, 1.0, 81):  # 120 deg of arc in 1.5 deg steps
        a = t * math.radians(60)
        v = np.array([math.sin(a), -0.1, math.cos(a)])
        v /= np.linalg.norm(v)
        res = robot.ik(pose_from_point_axis(92 * v, -v), near=prev, redundancy="null_space")
        assert res.ok, res.message
        if prev is not None:
            step = np.abs(res.q - prev)
            assert step[[0, 1, 2, 4, 5]].max() < math.radians(3), np.degrees(step)
        prev = res.q
        path.append(res.q)
    j3 = np.array(path)[:, 2]
    assert np.ptp(j3) > math.radians(10)  # J3 does vary along the path


def test_fk_jacobian_is_fk_and_jacobian_in_one_pass(robot):
    rng = np.random.default_rng(RNG_SEED + 40)
    for _ in range(20):
        q, q_other = random_q(robot, rng), random_q(robot, rng)
        robot.fk_jacobian(q_other)  # nothing left over from a previous configuration
        T, J = robot.fk_jacobian(q)
        np.testing.assert_array_equal(T, robot.fk(q))
        np.testing.assert_array_equal(J, robot.jacobian(q))
        T2, _ = robot.fk_jacobian(q_other)
        assert not np.array_equal(T2, T)  # a fresh pose, not a view of the shared data
