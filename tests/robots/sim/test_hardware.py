"""Simulated hardware: error model, servos (the compiled loop vs a numpy recurrence), backlash, encoders,
the SafeCommand-only joint layer, contact and the force sensor."""

import math

import numpy as np
import pytest

from stimnav.robots.sim.hardware import (
    DT,
    ContactModel,
    ErrorModel,
    ForceSensor,
    JointServos,
    PlaneSkin,
    ServoGains,
    SimulatedRobot,
    default_errors,
)
from stimnav.robots.models.najafi2009 import THESIS_SERVOS, najafi_gains
from stimnav.robots.models.registry import get_robot
from stimnav.registration.frames import invert, pose_difference
from stimnav.robots.control.supervisor import Supervisor


def reference_servo(g: ServoGains, q0, r, ticks, v0=None):
    """Plain tick-by-tick PD with the saturations, in numpy: what the compiled servo loop must equal."""
    q, v = np.array(q0, float), np.zeros(len(q0)) if v0 is None else np.array(v0, float)
    for _ in range(ticks):
        a = np.clip(g.kp * (r - q) - g.kd * v, -g.a_max, g.a_max)
        vn = np.clip(v + a * DT, -g.v_max, g.v_max)
        q = q + 0.5 * (v + vn) * DT
        v = vn
    return q, v


@pytest.mark.parametrize("step", [1e-3, 0.5])  # small: no limit binds; large: limits bind
def test_servo_chunks_equal_tick_by_tick(step):
    g = ServoGains(np.array([800.0, 400.0]), np.array([56.0, 40.0]), np.array([8.0, 300.0]), np.array([0.3, 9.0]))
    s = JointServos(g, np.zeros(2))
    r = np.array([step, 10 * step])
    s.r = r.copy()
    for k in (7, 13, 128, 300):  # chunks of several lengths, one longer than the table
        s.advance(k)
    q_ref, v_ref = reference_servo(g, np.zeros(2), r, 7 + 13 + 128 + 300)
    np.testing.assert_allclose(s.q, q_ref, atol=1e-12)
    np.testing.assert_allclose(s.v, v_ref, atol=1e-12)
    assert (s.saturated_ticks > 0) == (step > 0.1)


def test_servo_respects_rate_and_torque_limits():
    g = ServoGains(np.array([800.0]), np.array([56.0]), np.array([5.0]), np.array([0.2]))
    s = JointServos(g, np.zeros(1))
    s.r = np.array([1.0])
    qs = []
    for _ in range(800):  # 8 s: 5 s at the rate limit, then the settling
        s.advance(10)
        qs.append(s.q[0])
    v = np.diff(qs) / (10 * DT)
    assert np.max(np.abs(v)) <= 0.2 + 1e-9
    assert abs(qs[-1] - 1.0) < 1e-3  # and it gets there


def test_najafi_servos_are_the_thesis_plant():
    """najafi2009's servos in the room are the wrist's one servo model (tele-op runs it too):
    the thesis' PD gains on the DC-motor plant, damping 0.7, 10 V drive, Coulomb friction."""
    r = get_robot("najafi2009")
    g = najafi_gains(r)
    np.testing.assert_allclose(g.kd / (2 * np.sqrt(g.kp)), 0.7)
    # yaw: Kp = 1.4 V/deg, Kv = 0.06 Vs/deg (Fig. 2-12): kd/kp is Kv/Kp whatever the plant gain
    assert g.kd[0] / g.kp[0] == pytest.approx(0.06 / 1.4)
    yaw = THESIS_SERVOS["yaw"]
    assert g.a_max[0] == pytest.approx(1000 * yaw.gain * 10.0 / yaw.inertia)  # 10 V = Table 2-1's torque
    assert g.coulomb[0] == pytest.approx(1000 * yaw.coulomb / yaw.inertia)
    hw = SimulatedRobot(r, ErrorModel().scaled(0.0), seed=0)
    assert np.allclose(hw.servos.g.kp, g.kp) and np.allclose(hw.servos.g.coulomb, g.coulomb)


def test_coulomb_friction_decelerates_stops_and_breaks_away_exactly():
    """Against the closed forms of a mass under Coulomb friction c (no PD: kp = kd = 0)."""
    c, v0 = 2.0, 0.5005  # unit/s^2, unit/s: it stops within a tick, at 0.25025 s
    g = ServoGains(np.zeros(1), np.zeros(1), np.array([100.0]), np.array([10.0]), coulomb=np.array([c]),
                   accel_per_load=np.array([1.0]))
    s = JointServos(g, np.zeros(1))
    s.v[:] = v0
    s.advance(137)  # 0.137 s: still sliding, v = v0 - c t exactly
    assert s.v[0] == pytest.approx(v0 - c * 0.137, abs=1e-12)
    s.advance(500)  # stops at v0 / c, after v0^2 / (2 c), and stays (never reverses)
    assert s.v[0] == 0.0 and s.q[0] == pytest.approx(v0**2 / (2 * c), abs=1e-12)
    s.load[:] = -0.9 * c  # a load below the friction: it sticks
    s.advance(100)
    assert s.v[0] == 0.0 and s.q[0] == pytest.approx(v0**2 / (2 * c), abs=1e-12)
    s.load[:] = -3.0 * c  # above it: breaks away at (3c - c) from rest
    q1 = s.q[0]
    s.advance(200)
    assert s.v[0] == pytest.approx(2 * c * 0.2, abs=1e-12)
    assert s.q[0] - q1 == pytest.approx(0.5 * 2 * c * 0.2**2, abs=1e-12)


@pytest.mark.parametrize("name", ["kim2016", "zorn2012", "najafi2009"])
def test_zero_error_model_is_the_nominal_robot(name):
    r = get_robot(name)
    hw = SimulatedRobot(r, ErrorModel().scaled(0.0), seed=3)
    q = r.home()
    d_mm, d_rad = pose_difference(hw.robot_from_tool(), r.fk(q))
    assert d_mm < 1e-9 and d_rad < 1e-9


@pytest.mark.parametrize("name", ["kim2016", "zorn2012", "najafi2009"])
def test_default_error_model_is_seeded_and_of_realistic_size(name):
    r = get_robot(name)
    q = r.home()
    a = SimulatedRobot(r, seed=5).robot_from_tool()
    b = SimulatedRobot(r, seed=5).robot_from_tool()
    c = SimulatedRobot(r, seed=6).robot_from_tool()
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    d_mm, d_rad = pose_difference(a, r.fk(q))
    assert 0.2 < d_mm < 40.0 and math.degrees(d_rad) < 15.0
    # the parts of the model: kinematics differ even without the base error
    hw = SimulatedRobot(r, seed=5)
    inner = invert(hw.base_error) @ hw.robot_from_tool()
    assert pose_difference(inner, r.fk(q))[0] > 0.01


def test_backlash_and_encoder():
    r = get_robot("zorn2012")
    e = ErrorModel().scaled(0.0)
    e = ErrorModel(**{**e.__dict__, "backlash_deg": 0.2})
    hw = SimulatedRobot(r, e, seed=0)
    half = 0.5 * hw.backlash  # 0.1 deg on the revolute joints, none on J4
    assert half[0] == pytest.approx(math.radians(0.1)) and half[3] == 0.0
    q0 = hw.q_out.copy()
    hw.servos.r = hw.servos.q + np.radians(1.0)
    hw.advance(2000)
    # after a move the link trails the motor by half the play
    np.testing.assert_allclose(hw.servos.q - hw.q_out, half, atol=1e-9)
    hw.servos.r = hw.servos.q - 0.5 * half  # a reversal within the play: the link stays
    held = hw.q_out.copy()
    hw.advance(2000)
    np.testing.assert_allclose(hw.q_out, held, atol=1e-12)
    assert np.all(hw.q_out != q0)
    assert np.all(hw.q_out[half > 0] != hw.servos.q[half > 0])
    res = hw.encoder_res
    qm = hw.q_measured()
    np.testing.assert_allclose(np.round(qm / res) * res, qm)
    assert np.all(np.abs(qm - hw.servos.q) <= res / 2 + 1e-15)


def test_joints_accept_only_supervisor_commands():
    r = get_robot("zorn2012")
    hw = SimulatedRobot(r, seed=0)
    with pytest.raises(TypeError):
        hw.apply(r.home())
    sup = Supervisor(r, sink=hw.apply)
    sup.start(0.0, hw.q_measured())
    q = r.home()
    q[0] += 10.0  # far: the supervisor limits the step to the joint speed
    sup.command(0.01, q, hw.q_measured())
    assert hw.commands == 1
    assert abs(hw.servos.r[0] - r.home()[0]) <= r.max_speed[0] * 0.01 + 1e-12


def test_contact_and_force_sensor():
    skin = PlaneSkin(np.array([0.0, 0.0, 100.0]), np.array([0.0, 0.0, 2.0]))
    d, n = skin.depth(np.array([5.0, 3.0, 98.5]))
    assert d == pytest.approx(1.5) and np.allclose(n, [0, 0, 1])
    c = ContactModel(stiffness_n_per_mm=2.0, damping_ns_per_mm=0.0)
    assert c.force(1.5, 0.0) == pytest.approx(3.0)
    assert c.force(-0.5, 10.0) == 0.0
    s = ForceSensor(noise_n=0.1, cutoff_hz=1.0, seed=1)
    raws = []
    s.read(0.0, 0.0)
    for k in range(1, 2000):
        s.read(k * 0.01, 0.0)
        raws.append(s.raw)
    assert max(abs(x) for x in raws) <= 0.1
    # first-order 1 Hz filter: 63 % of a step after one time constant 1/(2 pi) s
    s = ForceSensor(noise_n=0.0, cutoff_hz=1.0)
    s.read(0.0, 0.0)
    tau = 1.0 / (2 * math.pi)
    n = 1000
    for k in range(1, n + 1):
        f = s.read(k * tau / n, 4.0)
    assert f == pytest.approx(4.0 * (1 - math.exp(-1.0)), rel=1e-6)
    spiky = ForceSensor(noise_n=0.0, spikes=((1.0, 1.1, 9.0),))
    spiky.read(1.05, 0.0)
    assert spiky.raw == 9.0


def test_error_model_validation():
    with pytest.raises(ValueError, match="base_mm"):
        ErrorModel(base_mm=-1.0)
    assert default_errors("kim2016").base_deg > default_errors("zorn2012").base_deg


def test_servo_steps_between_commands_equal_tick_by_tick():
    """Several short steps under one setpoint, then a new setpoint, then
    a step that makes a limit bind: each state equal to the plain recurrence."""
    g = ServoGains(np.array([800.0, 400.0]), np.array([56.0, 40.0]), np.array([8.0, 300.0]), np.array([0.3, 9.0]))
    s = JointServos(g, np.zeros(2))
    q, v = np.zeros(2), np.zeros(2)
    for r, steps in ((np.array([1e-3, 1e-2]), (1, 3, 5, 11, 12, 7)), (np.array([2e-3, -5e-3]), (17, 3, 20)),
                     (np.array([0.5, 5.0]), (4, 16))):
        s.r = r.copy()
        for k in steps:
            s.advance(k)
            q, v = reference_servo(g, q, r, k, v0=v)
            np.testing.assert_allclose(s.q, q, atol=1e-12)
            np.testing.assert_allclose(s.v, v, atol=1e-12)
    assert s.saturated_ticks > 0
