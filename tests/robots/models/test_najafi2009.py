"""najafi2009: the 4-DOF RCM ultrasound wrist of Najafi 2009 (Sec. 2.3-2.4)."""

from __future__ import annotations

import io
import math

import numpy as np
import pinocchio as pin
import pytest

from stimnav.robots.models.base import IKStatus
from stimnav.robots.models.najafi2009 import PD_GAINS, Najafi2009, beta2_eq26

RNG_SEED = 2009


@pytest.fixture(scope="module")
def robot():
    return Najafi2009()


def random_q(robot, rng):
    return rng.uniform(robot.lower, robot.upper)


def random_motors(robot, rng):
    return robot.motors_from_joints(random_q(robot, rng))


def test_fk_equals_eq_2_1_to_2_8_term_by_term(robot):
    """Pinocchio's open chain (with the closure joint) equals the thesis's matrices: Eq. 2.5's
    a_ij, Eq. 2.8's b_ij written out as printed."""
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(300):
        b1, b2, t3, r = q = random_q(robot, rng)
        sx, sy, sz = robot.S_axis(b1)
        c, s = math.cos(b2), math.sin(b2)
        a = np.array([
            [(sx**2 - 1) * (1 - c) + 1, sx * sy * (1 - c) - sz * s, sx * sz * (1 - c) + sy * s],
            [sx * sy * (1 - c) + sz * s, (sy**2 - 1) * (1 - c) + 1, sy * sz * (1 - c) - sx * s],
            [sx * sz * (1 - c) - sy * s, sy * sz * (1 - c) + sx * s, (sz**2 - 1) * (1 - c) + 1],
        ])
        cb, sb, c3, s3 = math.cos(b1), math.sin(b1), math.cos(t3), math.sin(t3)
        B = np.eye(4)
        for i in range(3):
            B[i, 0] = a[i, 0] * c3 + a[i, 1] * cb * s3 + a[i, 2] * sb * s3
            B[i, 1] = -a[i, 0] * s3 + a[i, 1] * cb * c3 + a[i, 2] * sb * c3
            B[i, 2] = -a[i, 1] * sb + a[i, 2] * cb
            B[i, 3] = -a[i, 1] * r * sb + a[i, 2] * r * cb
        np.testing.assert_allclose(robot.fk(q), B, atol=1e-12)
        np.testing.assert_allclose(robot.fk_thesis(q), B, atol=1e-12)


def test_eq_2_2_and_2_4_hold_for_the_two_plane_closure(robot):
    """Moving pantograph 1 alone (theta2 = 0) turns Z0 about X0 by beta1 with
    tan(theta1) = tan(beta1) / cos(alpha); S of Eq. 2.4 is pantograph 1's plane normal."""
    ca = math.cos(robot.alpha)
    for th1 in np.radians(np.linspace(-26, 26, 27)):
        q = robot.joints_from_motors([th1, 0.0, 0.0, 0.0])
        assert math.isclose(math.tan(th1), math.tan(q[0]) / ca, rel_tol=1e-12, abs_tol=1e-15)
        assert abs(q[1]) < 1e-12  # pantograph 2 at rest: no pitch
        z = robot.fk(q)[:3, 2]
        np.testing.assert_allclose(z, [0, -math.sin(q[0]), math.cos(q[0])], atol=1e-12)
        n1, _ = robot.plane_normals(th1, 0.0)
        np.testing.assert_allclose(robot.S_axis(q[0]), n1, atol=1e-12)


def test_pantograph_2_obeys_the_same_law_by_symmetry(robot):
    """At beta1 = 0 the second pantograph is the first turned 90 deg about Z0: its law must be
    Eq. 2.2's. The closure satisfies it; Eq. 2.6a as printed does not (except at alpha = 0)."""
    ca = math.cos(robot.alpha)
    for th2 in np.radians([-30.0, -12.0, 5.0, 21.0, 33.0]):
        q = robot.joints_from_motors([0.0, th2, 0.0, 0.0])
        assert math.isclose(math.tan(th2), math.tan(q[1]) / ca, rel_tol=1e-12)
    # the printed Eq. 2.6a: agrees at alpha = 0, not at alpha = 20 deg
    assert math.isclose(beta2_eq26(0.0, math.radians(21), 0.0), math.radians(21), rel_tol=1e-12)
    printed = math.degrees(beta2_eq26(0.0, math.radians(21), math.radians(20)))
    exact = math.degrees(Najafi2009(alpha_deg=20).joints_from_motors([0, math.radians(21), 0, 0])[1])
    assert abs(printed - 22.22) < 0.01 and abs(exact - 19.84) < 0.01


def test_probe_axis_always_passes_through_the_remote_centre(robot):
    rng = np.random.default_rng(RNG_SEED + 1)
    for _ in range(500):
        q = random_q(robot, rng)
        T = robot.fk(q)
        p, z = T[:3, 3], T[:3, 2]
        assert np.linalg.norm(np.cross(p, z)) < 1e-12 * max(1.0, np.linalg.norm(p))
        assert math.isclose(p @ z, q[3], abs_tol=1e-12)  # palpation = tip distance along the axis
        # every link of the probe's chain carries the same axis through O
        for name in ("pitch_link", "probe_mount", "probe"):
            M = robot.fk_links(q)[name]
            assert np.linalg.norm(np.cross(M[:3, 3], M[:3, 2])) < 1e-9


def test_motor_and_joint_maps_invert_each_other(robot):
    rng = np.random.default_rng(RNG_SEED + 2)
    for _ in range(500):
        q = random_q(robot, rng)
        np.testing.assert_allclose(robot.joints_from_motors(robot.motors_from_joints(q)), q, atol=1e-11)
        m = random_motors(robot, rng) + rng.normal(scale=0.02, size=4)
        np.testing.assert_allclose(robot.motors_from_joints(robot.joints_from_motors(m)), m, atol=1e-10)


def test_palpation_follows_the_ball_screw(robot):
    """Eq. 2.13: r = n P theta4 / (2 pi), P = 4 mm: one screw turn moves the probe 4 mm; with
    the wrist straight (psi = 0) the universal joints are coaxial and theta4 = theta4m."""
    for r in (-16.0, -4.0, 0.0, 1.0, 12.0):
        m = robot.motors_from_joints([0.0, 0.0, 0.0, r])
        assert math.isclose(m[3], 2 * math.pi * r / 4.0, abs_tol=1e-12)
    m = robot.motors_from_joints([0.0, 0.0, 0.3, 0.0])
    assert math.isclose(m[2], 0.3, abs_tol=1e-12)  # theta3 = theta3m when straight (Eq. 2.9)


def test_universal_joint_law_eq_2_9_to_2_11(robot):
    """Tilted, tan(theta3) = tan(theta3m) cos(phi1) / cos(pi - phi2), phi1 and phi2 from the
    triangle ORQ (OR = 420, OQ = 688 mm)."""
    q = np.radians([18.0, -11.0, 0.0, 0.0])
    z = robot.fk(q)[:3, 2]
    psi = math.acos(z[2])  # Eq. 2.12
    QR = math.sqrt(420**2 + 688**2 - 2 * 420 * 688 * math.cos(psi))
    phi1 = math.asin(math.sin(psi) * 420 / QR)  # Eq. 2.10
    phi2 = math.pi - math.asin(math.sin(psi) * 688 / QR)  # Eq. 2.11
    for th3m in np.radians([-80.0, -30.0, 10.0, 60.0]):
        q2 = robot.joints_from_motors(np.r_[robot.motors_from_joints(q)[:2], th3m, 0.0])
        assert math.isclose(math.tan(q2[2]), math.tan(th3m) * math.cos(phi1) / -math.cos(phi2), rel_tol=1e-10)
        assert abs(q2[2] - th3m) > 1e-4  # the tilt really changes the ratio


def test_each_motor_moves_only_its_own_degree_of_freedom(robot):
    rng = np.random.default_rng(RNG_SEED + 3)
    for _ in range(100):
        m = random_motors(robot, rng)
        q0 = robot.joints_from_motors(m)
        T0 = robot.fk(q0)
        _, n2 = robot.plane_normals(m[0], m[1])
        n1, _ = robot.plane_normals(m[0], m[1])
        for k, dm in ((0, 0.1), (1, -0.1), (2, 0.4), (3, 5.0)):
            m2 = m.copy()
            m2[k] += dm
            q2 = robot.joints_from_motors(m2)
            T2 = robot.fk(q2)
            if k == 0:  # pantograph 1: the probe stays in pantograph 2's (unmoved) plane
                assert abs(T2[:3, 2] @ n2) < 1e-12
                assert not np.allclose(T2[:3, 2], T0[:3, 2])
            elif k == 1:  # pantograph 2: the probe stays in pantograph 1's plane; yaw unchanged
                assert abs(T2[:3, 2] @ n1) < 1e-12
                assert math.isclose(q2[0], q0[0], abs_tol=1e-13)
            elif k == 2:  # rotation motor: only the roll changes; axis and tip stay
                np.testing.assert_allclose(q2[[0, 1, 3]], q0[[0, 1, 3]], atol=1e-12)
                np.testing.assert_allclose(T2[:3, 2:4], T0[:3, 2:4], atol=1e-12)
                assert abs(q2[2] - q0[2]) > 1e-3
            else:  # palpation motor: only r changes; the tip slides along the fixed axis
                np.testing.assert_allclose(q2[:3], q0[:3], atol=1e-12)
                np.testing.assert_allclose(T2[:3, :3], T0[:3, :3], atol=1e-12)
                assert np.linalg.norm(np.cross(T2[:3, 3] - T0[:3, 3], T0[:3, 2])) < 1e-9
                assert abs(q2[3] - q0[3]) > 1.0


def test_motor_range_matches_the_thesis_simulation(robot):
    """alpha = 20 deg: the +-25 deg yaw/pitch box needs motor angles within about +-35 deg
    (Fig. 2-9 simulates the motors over [-35, 35] deg)."""
    worst = max(
        abs(math.degrees(v))
        for s1 in (-1, 1) for s2 in (-1, 1)
        for v in robot.motors_from_joints(np.radians([25 * s1, 25 * s2, 0, 0]))[:2]
    )
    assert 34.0 < worst < 36.0
    # and the probe line stays far from both input axes (where a pantograph folds flat)
    closest = min(
        math.degrees(math.acos(abs(robot.fk(np.radians([25 * s1, 25 * s2, 0, 0]))[:3, 2] @ axis)))
        for s1 in (-1, 1) for s2 in (-1, 1) for axis in (robot.X_t, robot.Y_t)
    )
    assert closest > 45.0


def test_ik_round_trip_1000_random_reachable_poses(robot):
    rng = np.random.default_rng(RNG_SEED + 4)
    worst_q = worst_T = 0.0
    for _ in range(1000):
        q = random_q(robot, rng)
        T = robot.fk(q)
        res = robot.ik(T)
        assert res.ok, res.message
        worst_q = max(worst_q, np.abs(res.q - q).max())
        worst_T = max(worst_T, np.abs(robot.fk(res.q) - T).max())
    print(f"najafi round trip: joints {worst_q:.2g}, pose {worst_T:.2g}")
    assert worst_q < 1e-10 and worst_T < 1e-10


def finite_difference_jacobian(robot, q: np.ndarray, eps: float) -> np.ndarray:
    """Central differences of fk: position rows, then the rotation's log (world frame)."""
    Jn = np.zeros((6, len(q)))
    for i in range(len(q)):
        dq = np.zeros(len(q))
        dq[i] = eps
        Tp, Tm = robot.fk(q + dq), robot.fk(q - dq)
        Jn[:3, i] = (Tp[:3, 3] - Tm[:3, 3]) / (2 * eps)
        Jn[3:, i] = pin.log3(Tp[:3, :3] @ Tm[:3, :3].T) / (2 * eps)
    return Jn


def test_jacobian_matches_finite_differences(robot):
    rng = np.random.default_rng(RNG_SEED + 5)
    eps = 1e-6
    for _ in range(100):
        q = random_q(robot, rng)
        J = robot.jacobian(q)
        assert J.shape == (6, 4)
        np.testing.assert_allclose(J, finite_difference_jacobian(robot, q, eps), atol=1e-7)


def test_unreachable_and_out_of_limit_requests_say_why(robot):
    T = robot.fk(np.radians([10.0, 5.0, 20.0, 0.0]))
    off = T.copy()
    off[:3, 3] += 2.0 * T[:3, 0]  # the axis now misses O by 2 mm
    res = robot.ik(off)
    assert res.status is IKStatus.OUT_OF_REACH and "remote centre" in res.message
    up = np.diag([1.0, -1.0, -1.0, 1.0])  # probe pointing away from the patient
    assert robot.ik(up).status is IKStatus.OUT_OF_REACH
    steep = robot.fk_thesis(np.radians([30.0, 0.0, 0.0, 0.0]))  # yaw beyond +-25 deg
    res = robot.ik(steep)
    assert res.status is IKStatus.JOINT_LIMIT and "yaw" in res.message
    deep = robot.fk_thesis(np.array([0.0, 0.0, 0.0, 20.0]))  # beyond the 32 mm palpation stroke
    res = robot.ik(deep)
    assert res.status is IKStatus.JOINT_LIMIT and "palpation" in res.message
    assert not robot.within_limits(np.radians([0.0, 26.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="4 joints"):
        robot.fk(np.zeros(3))
    with pytest.raises(ValueError):
        robot.ik(np.full((4, 4), np.nan))
    with pytest.raises(ValueError, match="4 motors"):
        robot.joints_from_motors([0, 0, np.nan, 0])


def test_carriage_puts_the_remote_centre_on_the_entry_point():
    r = Najafi2009()
    entry = np.array([-40.0, -20.0, 95.0])
    r.place_rcm_at(entry)
    head_from_tool = r.head_from_robot @ r.fk(np.zeros(4))
    np.testing.assert_allclose(head_from_tool[:3, 3], entry, atol=1e-12)
    np.testing.assert_allclose(head_from_tool[:3, 2], [0, 0, -1], atol=1e-12)  # mounted pointing down
    # a tool pose through the entry point is reachable; one missing it is not
    q = np.radians([12.0, -8.0, 30.0, 0.0])
    q[3] = 4.0
    target_head = r.head_from_robot @ r.fk(q)
    res = r.ik(np.linalg.inv(r.head_from_robot) @ target_head)
    assert res.ok and np.allclose(res.q, q, atol=1e-10)
    with pytest.raises(ValueError, match="rotation"):
        Najafi2009.carriage_placement(entry, np.eye(3) * 2)


def test_pd_gains_are_the_thesis_values():
    assert PD_GAINS["yaw"] == {"kp_V_per_deg": 1.4, "kv_Vs_per_deg": 0.06}
    assert PD_GAINS["pitch"] == {"kp_V_per_deg": 1.4, "kv_Vs_per_deg": 0.06}
    assert PD_GAINS["palpation"] == {"kp_V_per_mm": 0.8, "kv_Vs_per_mm": 0.03}
    assert PD_GAINS["roll"] == {"kp_V_per_deg": 0.3, "kv_Vs_per_deg": 0.03}


def test_urdf_loads_in_yourdfpy_and_moves_with_the_joints(robot):
    import yourdfpy

    u = yourdfpy.URDF.load(io.StringIO(robot.urdf()))
    assert {j.name for j in robot.joints} <= set(u.actuated_joint_names)
    rng = np.random.default_rng(RNG_SEED + 6)
    for _ in range(20):
        q = random_q(robot, rng)
        u.update_cfg(robot.urdf_configuration(q))
        for name, M in robot.fk_links(q).items():
            np.testing.assert_allclose(u.get_transform(name, "base"), M, atol=1e-9)
        np.testing.assert_allclose(u.get_transform("probe", "base"), robot.fk(q), atol=1e-9)


def test_ik_focus_keeps_the_free_roll_at_the_seed(robot):
    q = np.array([math.radians(14.0), math.radians(-9.0), math.radians(70.0), 6.0])
    T = robot.fk(q)
    res = robot.ik_focus(T[:3, 3], T[:3, 2], near=q)
    assert res.ok and np.allclose(res.q, q, atol=1e-10)
    res = robot.ik_focus(T[:3, 3], T[:3, 2])  # no seed: roll 0
    assert res.ok and abs(res.q[2]) < 1e-12 and np.allclose(res.q[[0, 1, 3]], q[[0, 1, 3]], atol=1e-10)
    assert robot.ik_focus([5.0, 0.0, 10.0], [0.0, 0.0, 1.0]).status is IKStatus.OUT_OF_REACH
    with pytest.raises(ValueError):
        robot.ik_focus([0.0, 0.0, 1.0], [0.0, 0.0, 0.0])


def test_fk_jacobian_is_fk_and_jacobian_in_one_pass(robot):
    rng = np.random.default_rng(RNG_SEED + 40)
    for _ in range(20):
        q, q_other = random_q(robot, rng), random_q(robot, rng)
        robot.fk_jacobian(q_other)
        T, J = robot.fk_jacobian(q)
        np.testing.assert_array_equal(T, robot.fk(q))
        np.testing.assert_array_equal(J, robot.jacobian(q))
        T2, _ = robot.fk_jacobian(q_other)
        assert not np.array_equal(T2, T)
