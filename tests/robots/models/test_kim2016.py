"""kim2016 against Kim & Lee 2016: paper FK vs Pinocchio, closure, IK round trip,
Jacobian, limits, transmissibility, the Colin27 design, the URDF."""

from __future__ import annotations

import math
from pathlib import Path

import nibabel as nib
import numpy as np
import pytest
import yourdfpy
from scipy.optimize import least_squares

from stimnav.planning.subject.model import load_subject

from stimnav.robots.models.base import IKStatus, Joint
from stimnav.robots.models.kim2016 import (
    _RX_PI,
    ClosureError,
    Kim2016,
    closure_phi1,
    paper_fk,
    paper_transforms,
    spm_axes,
    transmissibility_index,
    transmissibility_map,
)
from stimnav.robots.models.kim2016_constants import DESIGN_POINTS_HEAD_MM, HEAD_FROM_ROBOT, P0_HEAD_MM
from stimnav.robots.models.kim2016_design import min_spread_centre, postcentral_design_points, radial_poses, spm_link_directions

COLIN = Path(__file__).resolve().parents[3] / "assets" / "source" / "colin27"


@pytest.fixture(scope="module")
def robot():
    return Kim2016()


def _random_configs(robot, n, seed=0, lower=None, upper=None):
    """n configurations inside [lower, upper] (default: the joint limits) that assemble."""
    rng = np.random.default_rng(seed)
    lo = robot.lower if lower is None else lower
    hi = robot.upper if upper is None else upper
    out = []
    while len(out) < n:
        q = rng.uniform(lo, hi)
        try:
            robot.phi1(q)
        except ClosureError:
            continue
        out.append(q)
    return out


def _angle_deg(a, b) -> float:
    return math.degrees(math.atan2(np.linalg.norm(np.cross(a, b)), float(np.dot(a, b))))


def _rot(axis, a):
    axis = np.asarray(axis, float)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * K @ K


# --- forward kinematics --------------------------------------------------------------------
def test_paper_fk_equals_pinocchio(robot):
    for q in _random_configs(robot, 300):
        T_paper = paper_fk(q, robot.geometry) @ _RX_PI
        assert np.abs(robot.fk(q) - T_paper).max() < 1e-9


def test_paper_frames_equal_pinocchio_links(robot):
    """F2, F3, F6 of the Pinocchio chain are the paper's A02, A03, A06 (Eq. 2-9)."""
    for q in _random_configs(robot, 50, seed=1):
        A = paper_transforms(q, robot.geometry)
        links = robot.fk_links(q)
        cum = np.eye(4)
        cums = []
        for Ai in A:
            cum = cum @ Ai
            cums.append(cum)
        for name, M in (("F2", cums[1]), ("F3", cums[2]), ("F4", cums[3]), ("F5", cums[4]), ("F6", cums[5])):
            assert np.abs(links[name] - M).max() < 1e-9, name


def test_focus_is_p6_and_beam_points_from_p3_to_focus(robot):
    for q in _random_configs(robot, 50, seed=2):
        T = robot.fk(q)
        p3 = robot.fk_links(q)["F3"][:3, 3]
        assert abs(np.linalg.norm(p3) - robot.r) < 1e-9  # Eq. 1: |P0 P3| = r, constant
        v = T[:3, 3] - p3
        assert abs(np.linalg.norm(v) - q[4]) < 1e-9  # d = |P3 P6|
        assert np.allclose(v / np.linalg.norm(v), T[:3, 2], atol=1e-12)


def test_fk_jacobian_matches_separate_calls(robot):
    q = _random_configs(robot, 1, seed=3)[0]
    T, J = robot.fk_jacobian(q)
    assert np.allclose(T, robot.fk(q)) and np.allclose(J, robot.jacobian(q))


# --- the closure (Eq. 8) -------------------------------------------------------------------
@pytest.mark.slow
def test_eq8_is_the_loop_closure_numerically(robot):
    """Independently of Eq. 8: find phi1, phi2 making the two legs' distal axes coincide
    (least squares from many starts); Eq. 8's + root is one of the two assemblies and the
    leg constraint holds."""
    g = robot.geometry

    def n_left(t1, p1):
        return spm_axes(t1, 0.0, p1, g)[4]

    def n_right(t2, p2):
        return _right_axis(g, t2, p2)

    for q in _random_configs(robot, 20, seed=4):
        t1, t2 = q[0], q[1]
        phi1 = closure_phi1(t1, t2, g["alpha"], g["beta"], g["gamma"], g["delta"], g["eta"])
        assemblies = []
        for s1 in np.linspace(-math.pi, math.pi, 7):
            for s2 in np.linspace(-math.pi, math.pi, 7):
                r = least_squares(lambda x: n_left(t1, x[0]) - n_right(t2, x[1]), [s1, s2], xtol=1e-15, ftol=1e-15)
                if np.linalg.norm(r.fun) < 1e-10:
                    a = (r.x[0] + math.pi) % (2 * math.pi) - math.pi
                    if not any(abs(math.remainder(a - b, 2 * math.pi)) < 1e-6 for b in assemblies):
                        assemblies.append(a)
        assert len(assemblies) == 2
        assert min(abs(math.remainder(phi1 - a, 2 * math.pi)) for a in assemblies) < 1e-7
        # the + sign is the mode where (w1 x n) . w2 < 0
        _, _, w1, w2, n = spm_axes(t1, t2, phi1, g)
        assert np.dot(np.cross(w1, n), w2) < 0
        assert abs(np.dot(n, w2) - math.cos(g["gamma"])) < 1e-12


def _right_axis(g, t2, p2):
    def ry(a):
        return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])

    def rz(a):
        return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])

    return (ry(g["eta"]) @ rz(t2) @ ry(g["delta"]) @ rz(p2) @ ry(g["gamma"]))[:, 2]


def test_closure_rejects_unassembled_legs():
    # Table I's legs always meet (w1, w2 are at most 42 + 20 + 42 = 104 deg apart, under
    # beta + gamma = 160); with 30 deg distal arcs and the elbows spread apart they cannot.
    short = Kim2016(beta_deg=30.0, gamma_deg=30.0)
    with pytest.raises(ClosureError, match="assemble"):
        short.fk(np.array([math.pi, 0.0, 0.0, 0.0, 60.0]))
    assert np.isfinite(short.fk(np.array([0.0, 0.0, 0.0, 0.0, 60.0]))).all()


def test_urdf_right_leg_meets_the_left_leg(robot):
    for q in _random_configs(robot, 20, seed=5):
        links = robot.fk_links(q)
        n_left = links["F2"][:3, 2]
        right = links["right_distal"][:3, :3] @ np.array(
            [math.sin(robot.geometry["gamma"]), 0, math.cos(robot.geometry["gamma"])])
        assert np.allclose(n_left, right, atol=1e-12)


# --- inverse kinematics -----------------------------------------------------------------
def test_ik_fk_round_trip_1000_poses(robot):
    rng = np.random.default_rng(7)
    worst_p, worst_a, found_original = 0.0, 0.0, 0
    for q in _random_configs(robot, 1000, seed=6):
        T = robot.fk(q)
        seed = q + rng.normal(0, 0.05, 5) * np.array([1, 1, 1, 1, 20])
        res = robot.ik(T, near=seed)
        assert res.status is IKStatus.OK, res.message
        assert robot.within_limits(res.q)
        T2 = robot.fk(res.q)
        worst_p = max(worst_p, np.linalg.norm(T2[:3, 3] - T[:3, 3]))
        worst_a = max(worst_a, _angle_deg(T2[:3, 2], T[:3, 2]))
        found_original += any(np.abs(s - q).max() < 1e-6 for s in res.solutions)
    assert worst_p < 1e-6 and worst_a < 1e-6, (worst_p, worst_a)
    assert found_original == 1000  # the generating joints are always among the branches


def test_ik_every_branch_reproduces_the_pose(robot):
    for q in _random_configs(robot, 100, seed=8):
        T = robot.fk(q)
        sols, _ = robot.ik_all(T[:3, 3], T[:3, 2])
        assert sols
        for s in sols:
            T2 = robot.fk(s)
            assert np.linalg.norm(T2[:3, 3] - T[:3, 3]) < 1e-6
            assert _angle_deg(T2[:3, 2], T[:3, 2]) < 1e-6


def test_ik_returns_the_branch_nearest_the_seed(robot):
    q = _random_configs(robot, 1, seed=9)[0]
    wide = Kim2016(joints=[Joint(j.name, j.kind, -180, 180, j.max_speed) if j.kind == "revolute"
                           else Joint(j.name, j.kind, 0, 300, j.max_speed) for j in robot.joints])
    T = wide.fk(q)
    res = wide.ik(T)
    assert len(res.solutions) >= 2
    for s in res.solutions:
        r = wide.ik(T, near=s)
        assert np.abs(r.q - s).max() < 1e-9


def test_ik_paper_branch_is_the_papers_formulas(robot):
    """ik_paper uses Eq. 12 (-), Eq. 15 (+), Eq. 17 as printed and Eq. 22-24, as the paper."""
    g = robot.geometry
    for q in _random_configs(robot, 30, seed=10):
        T = robot.fk(q)
        s = robot.ik_paper(T[:3, 3], T[:3, 2])
        if s is None:
            continue
        p, sd = T[:3, 3], T[:3, 2]
        t = -p @ sd - math.sqrt((p @ sd) ** 2 + robot.r ** 2 - p @ p)  # Eq. 12
        p3 = t * sd + p  # Eq. 10
        assert np.allclose(robot.fk_links(s)["F3"][:3, 3], p3, atol=1e-9)
        A03 = np.eye(4)
        for Ai in paper_transforms(s, g)[:3]:
            A03 = A03 @ Ai
        pp = np.linalg.solve(A03, np.r_[p, 1.0])[:3]  # Eq. 18
        assert abs(np.linalg.norm(pp) - s[4]) < 1e-9  # Eq. 22
        assert abs(math.tan(s[2]) - (-pp[1] / pp[2])) < 1e-6 * (1 + abs(math.tan(s[2])))  # Eq. 23
        assert abs(s[3] - math.atan(-pp[0] / math.hypot(pp[1], pp[2]))) < 1e-9  # Eq. 24


def test_joint_limits_enforced():
    narrow = Kim2016(joints=[Joint("theta1", "revolute", 60, 180, 60), Joint("theta2", "revolute", -110, 55, 60),
                             Joint("theta3", "revolute", -35, 35, 60), Joint("theta4", "revolute", -35, 35, 60),
                             Joint("d", "prismatic", 45, 50, 10)])
    # Radial beam to a focus 63 mm from P0: P3 is at r along the same ray, so d = r - 63
    # whatever the branch, which the 45..50 mm stage cannot give.
    u = HEAD_FROM_ROBOT[:3, :3].T @ (DESIGN_POINTS_HEAD_MM[5] - P0_HEAD_MM)
    u /= np.linalg.norm(u)
    res = narrow.ik_focus(63.0 * u, -u)
    assert res.status is IKStatus.JOINT_LIMIT and res.q is None
    assert "d=62.00 mm" in res.message and "45..50" in res.message
    assert Kim2016().ik_focus(63.0 * u, -u).ok  # the real stage reaches it
    assert not narrow.within_limits(np.array([1.5, 0.0, 0.0, 0.0, 60.0]))
    with pytest.raises(ValueError, match="5 joints"):
        narrow.to_internal([1.0, 2.0])
    with pytest.raises(ValueError, match="finite"):
        narrow.to_internal([1.0, 2.0, float("nan"), 0.0, 50.0])
    with pytest.raises(ValueError, match="finite"):
        narrow.fk([1.0, 2.0, float("nan"), 0.0, 50.0])


def test_unreachable_requests_say_why(robot):
    far = robot.ik_focus(np.array([0.0, 0.0, 400.0]), np.array([1.0, 0.0, 0.0]))
    assert far.status is IKStatus.OUT_OF_REACH and "sphere r" in far.message
    # P3 would have to sit on -z0, 180 deg from the theta1 axis; the SPM's distal axis
    # stays within alpha + beta = 122 deg of it.
    back = robot.ik_focus(np.array([0.0, 0.0, -60.0]), np.array([0.0, 0.0, 1.0]))
    assert back.status is IKStatus.OUT_OF_REACH and "SPM" in back.message
    with pytest.raises(ValueError):
        robot.ik_focus(np.zeros(3), np.zeros(3))


def test_singular_pose_is_reported():
    # theta4 = 90 deg puts the beam on the theta3 axis (RRP gimbal). Other SPM branches
    # reach the same pose regularly, so the limits keep only this branch's SPM angles.
    only = Kim2016(joints=[Joint("theta1", "revolute", 115, 125, 60), Joint("theta2", "revolute", -25, -15, 60),
                           Joint("theta3", "revolute", -180, 180, 60), Joint("theta4", "revolute", -180, 180, 60),
                           Joint("d", "prismatic", 0, 300, 10)])
    q = np.array([math.radians(120), math.radians(-20), 0.3, math.pi / 2, 60.0])
    res = only.ik(only.fk(q))
    assert res.status is IKStatus.SINGULAR and "theta3 is undetermined" in res.message
    assert res.q is None and res.solutions
    assert "theta3" in only.singularity(q) and only.singularity(q + np.array([0, 0, 0, -0.2, 0])) == ""


# --- Jacobian --------------------------------------------------------------------------------
def test_jacobian_matches_finite_differences(robot):
    h = 1e-6
    for q in _random_configs(robot, 40, seed=11):
        J = robot.jacobian(q)
        Jn = np.zeros((6, 5))
        for i in range(5):
            dq = np.zeros(5)
            dq[i] = h
            Tp, Tm = robot.fk(q + dq), robot.fk(q - dq)
            Jn[:3, i] = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
            W = (Tp[:3, :3] @ Tm[:3, :3].T - Tm[:3, :3] @ Tp[:3, :3].T) / (4 * h)  # skew(omega)
            Jn[3:, i] = [W[2, 1], W[0, 2], W[1, 0]]
        assert np.abs(J - Jn).max() < 1e-5 * (1 + np.abs(J).max()), np.abs(J - Jn).max()


def test_closure_derivatives_match_finite_differences(robot):
    g = robot.geometry
    h = 1e-7
    for q in _random_configs(robot, 40, seed=12):
        d1, d2 = robot.closure_derivatives(q)
        f = lambda a, b: closure_phi1(a, b, g["alpha"], g["beta"], g["gamma"], g["delta"], g["eta"])  # noqa: E731
        n1 = math.remainder(f(q[0] + h, q[1]) - f(q[0] - h, q[1]), 2 * math.pi) / (2 * h)
        n2 = math.remainder(f(q[0], q[1] + h) - f(q[0], q[1] - h), 2 * math.pi) / (2 * h)
        assert abs(d1 - n1) < 1e-5 * (1 + abs(d1)) and abs(d2 - n2) < 1e-5 * (1 + abs(d2))


# --- moment transmissibility (Eq. 25-28) -----------------------------------------------
def test_transmissibility_is_the_condition_of_the_spm_jacobian(robot):
    """I = sigma_max / sigma_min of d n / d(theta1, theta2), the SPM's input -> output map
    (|n dot| = |omega| for omega normal to n), by finite differences."""
    g = robot.geometry
    h = 1e-6

    def n_of(t1, t2):
        return spm_axes(t1, t2, closure_phi1(t1, t2, g["alpha"], g["beta"], g["gamma"], g["delta"], g["eta"]), g)[4]

    for q in _random_configs(robot, 40, seed=13):
        G = np.column_stack([(n_of(q[0] + h, q[1]) - n_of(q[0] - h, q[1])) / (2 * h),
                             (n_of(q[0], q[1] + h) - n_of(q[0], q[1] - h)) / (2 * h)])
        sv = np.linalg.svd(G, compute_uv=False)
        i = transmissibility_index(q[0], q[1], g)
        assert i >= 1.0
        assert abs(i - sv[0] / sv[1]) < 1e-5 * i


def _target_workspace(robot):
    """The paper's target poses on our design points: focus at Q_i, beam toward P0."""
    P = (DESIGN_POINTS_HEAD_MM - P0_HEAD_MM) @ HEAD_FROM_ROBOT[:3, :3]
    S = -P / np.linalg.norm(P, axis=1, keepdims=True)
    assert np.allclose(radial_poses(P)[1], S)
    return P, S


def test_postcentral_strip_reached_and_transmissibility_within_papers_target(robot):
    """All 30 design points are reached within the joint limits, and the paper's claim
    I <= 1.25 (Sec. IV-A) holds over this target workspace for our placement, computed."""
    P, S = _target_workspace(robot)
    idx = []
    for p, s in zip(P, S):
        res = robot.ik_focus(p, s)
        assert res.ok, res.message
        T = robot.fk(res.q)
        assert np.linalg.norm(T[:3, 3] - p) < 1e-6
        idx.append(robot.transmissibility(robot.ik_paper(p, s)))
    assert max(idx) <= 1.25, max(idx)
    assert min(idx) >= 1.0


def test_transmissibility_with_normal_incidence_beams(robot):
    """The beams planning will ask for enter the skin perpendicularly (here: from the
    nearest skin vertex); they tilt up to ~20 deg from radial. Computed: reached, and
    I <= 1.25 still holds for our placement."""
    skin = np.asarray(load_subject("colin27").skin.vertices, float)
    Q = DESIGN_POINTS_HEAD_MM
    entry = skin[np.argmin(np.linalg.norm(skin[None] - Q[:, None], axis=2), axis=1)]
    R = HEAD_FROM_ROBOT[:3, :3]
    idx = []
    for q_head, e in zip(Q, entry):
        s = (q_head - e) / np.linalg.norm(q_head - e)
        res = robot.ik_focus(R.T @ (q_head - P0_HEAD_MM), R.T @ s)
        assert res.ok, res.message
        idx.append(robot.transmissibility(res.q))
    assert max(idx) <= 1.25, max(idx)


def test_drawn_spm_clears_the_skin(robot):
    """The SPM's arcs (at arc_radius_mm) and the servos 22 mm under them stay outside the
    built-in skin at every target pose."""
    skin = load_subject("colin27").skin
    P, S = _target_workspace(robot)
    R, p0 = HEAD_FROM_ROBOT[:3, :3], HEAD_FROM_ROBOT[:3, 3]
    dirs = np.vstack([spm_link_directions(robot, robot.ik_focus(p, s).q) for p, s in zip(P, S)]) @ R.T
    loc, _, _ = skin.ray.intersects_location(np.repeat(p0[None], len(dirs), 0), dirs)
    assert len(loc) > 0
    assert np.linalg.norm(loc - p0, axis=1).max() < robot.arc_radius_mm - 22.0


def test_transmissibility_map(robot):
    t1, t2, m = transmissibility_map(robot, n=9)
    assert m.shape == (9, 9) and np.all(m[np.isfinite(m)] >= 1.0)
    assert m[3, 5] == pytest.approx(transmissibility_index(t1[3], t2[5], robot.geometry))


def test_head_from_robot_places_the_focus_on_the_cortex(robot):
    P, S = _target_workspace(robot)
    q = robot.ik_focus(P[0], S[0]).q
    focus_head = robot.head_from_robot @ np.r_[robot.fk(q)[:3, 3], 1.0]
    assert np.linalg.norm(focus_head[:3] - DESIGN_POINTS_HEAD_MM[0]) < 1e-6


# --- the design for the built-in head -----------------------------------------------------
def test_p0_minimises_the_spread_of_distances():
    p0 = min_spread_centre(DESIGN_POINTS_HEAD_MM)
    assert np.linalg.norm(p0 - P0_HEAD_MM) < 1e-3
    assert np.allclose(HEAD_FROM_ROBOT[:3, 3], P0_HEAD_MM)
    spread = lambda c: np.std(np.linalg.norm(DESIGN_POINTS_HEAD_MM - c, axis=1))  # noqa: E731
    rng = np.random.default_rng(0)
    for _ in range(50):
        assert spread(P0_HEAD_MM + rng.normal(0, 2.0, 3)) > spread(P0_HEAD_MM)


def test_min_spread_centre_finds_a_sphere_centre():
    rng = np.random.default_rng(1)
    c = np.array([3.0, -20.0, 10.0])
    u = rng.normal(size=(30, 3))
    u[:, 2] = np.abs(u[:, 2])  # a cap, like a strip on the head
    pts = c + 70.0 * u / np.linalg.norm(u, axis=1, keepdims=True)
    assert np.linalg.norm(min_spread_centre(pts) - c) < 1e-6


def test_design_constants_reproduce_from_the_meshes(robot):
    cortex = nib.load(str(COLIN / "cortex_20484.surf.gii")).agg_data("pointset").astype(float)
    scalp = nib.load(str(COLIN / "scalp_2562.surf.gii")).agg_data("pointset").astype(float)
    Q = postcentral_design_points(cortex)
    assert np.abs(Q - DESIGN_POINTS_HEAD_MM).max() < 1e-6
    assert np.all(Q[:, 0] < 0) and np.all((Q[:, 1] >= -40) & (Q[:, 1] <= -20))
    # P0 near the head centre (the scalp's centroid); the RRP centre P3 clears the scalp
    # by >= 25 mm at every target pose.
    assert np.linalg.norm(P0_HEAD_MM - scalp.mean(0)) < 20.0
    P, S = _target_workspace(robot)
    for p, s in zip(P, S):
        q = robot.ik_focus(p, s).q
        p3_head = (robot.head_from_robot @ robot.fk_links(q)["F3"])[:3, 3]
        assert np.linalg.norm(scalp - p3_head, axis=1).min() > 25.0


# --- URDF -------------------------------------------------------------------------------------
def test_urdf_loads_in_yourdfpy_and_moves_with_the_joints(robot, tmp_path):
    f = tmp_path / "kim2016.urdf"
    f.write_text(robot.urdf())
    u = yourdfpy.URDF.load(str(f))
    assert set(u.actuated_joint_names) == {"theta1", "theta2", "theta3", "theta4", "d", "phi1", "phi2"}
    prev = None
    for q in _random_configs(robot, 5, seed=14):
        cfg = robot.urdf_configuration(q)
        u.update_cfg(cfg)
        links = robot.fk_links(q)
        for name, M in links.items():
            assert np.abs(u.get_transform(name, "F0") - M).max() < 1e-9, name
        assert np.abs(u.get_transform("tool", "F0") - robot.fk(q)).max() < 1e-9
        if prev is not None:
            assert np.abs(u.get_transform("F6", "F0") - prev).max() > 1e-3
        prev = u.get_transform("F6", "F0")
    assert len(u.scene.geometry) > 10  # the arcs, servos and transducer are drawn
