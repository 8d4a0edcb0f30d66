"""Controllers: Eq. 30 steps, trajectories, corrections, the force loop, open vs closed loop
in the room, and the stop reaching the joints."""

import numpy as np
import pytest

from stimnav.robots.control import controllers as C
from stimnav.robots.experiments import papers as X
from stimnav.robots.sim.hardware import ErrorModel, PlaneSkin
from stimnav.robots.models.registry import get_robot
from stimnav.registration.frames import exp_so3, make_pose


@pytest.mark.parametrize("name,kind", [("zorn2012", "pose"), ("kim2016", "beam"), ("zorn2012", "tangential")])
def test_eq30_step_removes_a_small_pose_error(name, kind):
    r = get_robot(name)
    q = r.home() if name == "kim2016" else r.ik(r.fk(r.home()) @ make_pose(p=[0, 0, 10.0])).q
    T = r.fk(q)
    target = T @ make_pose(exp_so3([0.01, -0.008, 0.005]), [0.8, -0.6, 0.4])
    space = C.task_space(r, contact=(kind == "tangential"))
    assert space.kind == kind
    e0 = np.linalg.norm(C.task_error(kind, target, T)[0])
    dq, _ = C.joint_step(r, q, space, target, T, gain=1.0)
    e1 = np.linalg.norm(C.task_error(kind, target, r.fk(q + dq))[0])
    assert e1 < 0.05 * e0
    if name == "zorn2012":
        assert dq[2] == 0.0  # J3 is held by hand
        if kind == "tangential":
            assert dq[3] == 0.0  # J4 belongs to the force loop


def test_beam_error_ignores_rotation_about_the_beam():
    T = make_pose(p=[1.0, 2.0, 3.0])
    spun = T @ make_pose(exp_so3([0, 0, 0.7]))
    e, _ = C.task_error("beam", spun, T)
    assert np.allclose(e, 0.0)
    e, _ = C.task_error("pose", spun, T)
    assert np.linalg.norm(e[3:]) == pytest.approx(0.7)


def test_quintic_within_speed_limits():
    vmax = np.array([0.2, 6.0])
    T, path = C.quintic(np.zeros(2), np.array([1.0, 10.0]), vmax, fraction=0.8)
    ts = np.linspace(0, T, 2001)
    Q = np.array([path(t) for t in ts])
    v = np.abs(np.diff(Q, axis=0)) / np.diff(ts)[:, None]
    assert np.all(v.max(axis=0) <= 0.8 * vmax * (1 + 1e-3))
    np.testing.assert_allclose(Q[0], 0.0)
    np.testing.assert_allclose(Q[-1], [1.0, 10.0])


def test_correction_table_interpolates():
    t = C.CorrectionTable(k=2)
    t.add(make_pose(p=[0, 0, 0]), np.array([1.0, 0.0]))
    t.add(make_pose(p=[10, 0, 0]), np.array([3.0, 0.0]))
    np.testing.assert_allclose(t.correction(make_pose(p=[0, 0, 0])), [1.0, 0.0])
    np.testing.assert_allclose(t.correction(make_pose(p=[5, 0, 0])), [2.0, 0.0])  # equal weights
    assert 1.0 < t.correction(make_pose(p=[2, 0, 0]))[0] < 2.0
    with pytest.raises(ValueError):
        C.CorrectionTable().correction(np.eye(4))


def _zorn_scene(errors=None, seed=0):
    r = get_robot("zorn2012")
    poses, skins = X.sphere_targets(1)
    r.choose_j3([np.linalg.inv(r.head_from_robot) @ T for T in poses], apply=True)
    return X.Scene(r, poses, skins, errors=errors, seed=seed)


@pytest.mark.slow
def test_open_loop_error_comes_from_the_model_errors():
    # a perfect robot: open loop lands within servo/encoder/tracker-placement error
    scene = _zorn_scene(ErrorModel().scaled(0.0))
    room = scene.room()
    room.run(C.open_loop(room.ctx, scene.targets[0], C.MoveConfig()))
    e = X.pose_errors(scene.robot, room.true_image_from_tool(), scene.targets[0])
    assert e["position_error_mm"] < 0.3 and e["orientation_error_deg"] < 0.2
    # the default error model: millimetres, which the closed loop removes
    scene = _zorn_scene()
    room = scene.room()
    room.run(C.open_loop(room.ctx, scene.targets[0], C.MoveConfig()))
    e_open = X.pose_errors(scene.robot, room.true_image_from_tool(), scene.targets[0])
    res = room.run(C.closed_loop(room.ctx, scene.targets[0], C.MoveConfig(), skip_open_loop=True))
    e_closed = X.pose_errors(scene.robot, room.true_image_from_tool(), scene.targets[0])
    assert e_open["position_error_mm"] > 1.0
    assert e_closed["position_error_mm"] < 0.3 and e_closed["orientation_error_deg"] < 0.1
    assert res.ok and res.iterations >= 1
    assert res.history[0][0] > res.history[-1][0]


def test_force_loop_contact_and_retraction():
    scene = _zorn_scene()
    room = scene.room()
    ctx = room.ctx
    fcfg = C.ForceConfig(reference_n=4.0)
    res = room.run(C.open_loop(ctx, scene.targets[0], C.MoveConfig(), approach_axis=3))
    q_before = ctx.q_cmd[3]
    assert res.ok and q_before == pytest.approx(res.q_goal[3] - 15.0, abs=1e-6)
    room.skin = scene.skins[0]
    room.contact_enabled = True
    loop = room.run(C.approach(ctx, fcfg, res.q_goal[3], settle_s=3.0))
    assert loop.state == "force"
    assert abs(room.force_true_n - 4.0) < 0.3
    assert ctx.q_cmd[3] > q_before  # J4 went forward to the contact
    q_contact = ctx.q_cmd[3]
    # the head leaves the coil: contact lost -> the loop retracts J4 by retract_mm
    room.skin = PlaneSkin(scene.skins[0].point_mm - 30.0 * scene.skins[0].normal, scene.skins[0].normal)
    room.run(None, 8.0)
    assert loop.state == "retracted"
    # until the loss is detected the force loop creeps on at no more than the approach speed
    assert q_contact - fcfg.retract_mm <= loop.retract_to <= q_contact - fcfg.retract_mm + 2.0
    assert ctx.q_cmd[3] <= loop.retract_to + 0.2
    assert [s for _, s in loop.events][-2:] == ["retract", "retracted"]


def test_stop_reaches_the_joints_in_the_same_tick():
    scene = _zorn_scene()
    room = scene.room()
    room.keep_commands = True
    room.run(None, 0.5)
    room.supervisor.operator_stop(room.t, "test")
    t_stop = room.t
    room.run(None, 0.1)
    first = next(c for c in room.commands if c.t >= t_stop)
    assert first.hold and first.t - t_stop <= room.control_period_s
    hold_q = np.array(first.q)
    assert all(np.allclose(c.q, hold_q) for c in room.commands if c.t >= t_stop)


@pytest.mark.parametrize("kind", ["pose", "tangential"])
@pytest.mark.parametrize("angle", [1e-9, 1e-3, 0.5, 3.14159])
def test_joint_step_error_rows_equal_task_error(kind, angle):
    """joint_step works the error out on floats; it must be task_error's, up to a half turn."""
    r = get_robot("zorn2012")
    rng = np.random.default_rng(3)
    T = make_pose(exp_so3(rng.normal(size=3)), rng.normal(size=3) * 10)
    w = rng.normal(size=3)
    target = make_pose(exp_so3(w * angle / np.linalg.norm(w)) @ T[:3, :3], rng.normal(size=3))
    space = C.TaskSpace(kind, (0, 1, 4, 5, 6) if kind == "tangential" else (0, 1, 3, 4, 5, 6))
    _, e = C.joint_step(r, r.home(), space, target, T)
    np.testing.assert_allclose(e, C.task_error(kind, target, T)[0], atol=1e-12)


def _reference_step(J, kind, columns, target, T, lam):
    """Eq. 30 as written: damped_pinv(M J) @ task_error on the task's columns, zeros elsewhere."""
    e, M = C.task_error(kind, target, T)
    dq = np.zeros(J.shape[1])
    dq[list(columns)] = C.damped_pinv((M @ J)[:, list(columns)], lam) @ e
    return dq, e


@pytest.mark.parametrize("name,kind", [("zorn2012", "pose"), ("zorn2012", "tangential"), ("zorn2012", "beam"),
                                       ("kim2016", "beam"), ("kim2016", "pose"), ("najafi2009", "pose")])
@pytest.mark.parametrize("masked", [False, True])
def test_joint_step_kernel_equals_damped_pinv_of_task_error(name, kind, masked):
    r = get_robot(name)
    rng = np.random.default_rng(11)
    n = r.dof
    columns = tuple(range(n))
    if masked:
        columns = (0, 1, 4, 5, 6) if kind == "tangential" else tuple(j for j in range(n) if j != 1)
    space = C.TaskSpace(kind, columns)
    for trial in range(8):
        q = r.lower + (r.upper - r.lower) * rng.uniform(0.2, 0.8, n)
        T = r.fk(q)
        # small, large and near-half-turn rotation errors, random offsets
        angle = (1e-3, 0.3, 2.0, 3.14159)[trial % 4]
        w = rng.normal(size=3)
        target = make_pose(exp_so3(w * angle / np.linalg.norm(w)) @ T[:3, :3], T[:3, 3] + rng.normal(size=3) * 5)
        for lam in (1e-3, 0.5):
            dq, e = C.joint_step(r, q, space, target, T, gain=1.0, lam=lam)
            dq_ref, e_ref = _reference_step(r.jacobian(q), kind, columns, target, T, lam)
            # (near a half turn acos amplifies the last bit of the trace: 1e-16 / sin(th))
            np.testing.assert_allclose(e, e_ref, rtol=0, atol=1e-12 if angle < 3 else 1e-9)
            # both solve the damped normal equations: equal up to its conditioning's rounding
            Jr = (C.task_error(kind, target, T)[1] @ r.jacobian(q))[:, list(columns)]
            cond = np.linalg.cond(Jr @ Jr.T + lam * lam * np.eye(len(Jr)))
            np.testing.assert_allclose(dq, dq_ref, rtol=0, atol=100 * np.finfo(float).eps * cond * np.abs(dq_ref).max())
            assert np.all(dq[[j for j in range(n) if j not in columns]] == 0.0)
        dq2, _ = C.joint_step(r, q, space, target, T, gain=0.7)
        np.testing.assert_allclose(dq2, 0.7 * C.joint_step(r, q, space, target, T)[0], rtol=1e-14)


@pytest.mark.parametrize("kind", ["pose", "tangential", "beam"])
def test_track_kernel_is_the_corrected_target_step_within_the_limits(kind):
    """The compensation cycle: the target T moved by the learnt correction (Rc T, + cp), one
    Eq. 30 step from the last command, clamped to the joint limits."""
    r = get_robot("zorn2012")
    rng = np.random.default_rng(5)
    columns = (0, 1, 4, 5, 6) if kind == "tangential" else (0, 1, 3, 4, 5, 6)
    mask = C._column_mask(columns, r.dof)
    lo, hi = r.lower, r.upper
    clamped = 0
    for _ in range(10):
        q = lo + (hi - lo) * rng.uniform(0.02, 0.98, r.dof)
        Tm, J = r.fk_jacobian(q)
        T = make_pose(exp_so3(rng.normal(size=3) * 0.1) @ Tm[:3, :3], Tm[:3, 3] + rng.normal(size=3) * 20)
        Rc, cp = exp_so3(rng.normal(size=3) * 0.05), rng.normal(size=3) * 3
        Tc = make_pose(Rc @ T[:3, :3], T[:3, 3] + cp)
        dq_ref, _ = _reference_step(J, kind, columns, Tc, Tm, 1e-3)
        q_ref = np.clip(q + dq_ref, lo, hi)
        got = C._track_kernel(J, T, Rc, cp, Tm, q, lo, hi, mask, 1e-3, C._kind_code(kind))
        np.testing.assert_allclose(got, q_ref, rtol=1e-9, atol=1e-9)
        clamped += int(np.any((q + dq_ref < lo) | (q + dq_ref > hi)))
    assert clamped > 0  # the limits were exercised


def test_joint_step_without_damping_on_no_joints_raises():
    r = get_robot("zorn2012")
    T = r.fk(r.home())
    with pytest.raises(np.linalg.LinAlgError):
        C.joint_step(r, r.home(), C.TaskSpace("pose", ()), T @ make_pose(p=[1.0, 0, 0]), T, lam=0.0)
    with pytest.raises(ValueError, match="unknown task kind"):
        C.joint_step(r, r.home(), C.TaskSpace("twist", (0,)), T, T)
