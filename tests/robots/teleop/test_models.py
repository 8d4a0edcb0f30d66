"""Hand-controller, servos, contact, force sensor, virtual surface, link: each against
numbers the test works out itself."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stimnav.robots.models.najafi2009 import THESIS_SERVOS, Najafi2009
from stimnav.robots.sim.hardware import ForceSensor, JointServos
from stimnav.robots.teleop.contact import ScalpContact, VirtualSurface
from stimnav.robots.teleop.link import COMMAND, LinkImpairment, Packet, Receiver, SimLink
from stimnav.robots.teleop.master import SCRIPTS, HandController, script

DEG = math.pi / 180
SERVOS = list(THESIS_SERVOS.values())  # yaw, pitch, roll, palpation: the wrist's joint order


def wrist_servo() -> JointServos:
    """The wrist's servos as tele-op runs them (the simulated room's servo model)."""
    return JointServos(Najafi2009().servo_gains(), np.zeros(4))


# --- hand-controller ---------------------------------------------------------------------
def test_hand_controller_cone_and_limits():
    hc = HandController()
    assert hc.max_tilt == pytest.approx(35 * DEG)  # 70 deg vertex angle
    q = hc.clamp([30 * DEG, 30 * DEG, 50 * DEG, 40.0])
    assert hc.tilt(q) == pytest.approx(35 * DEG, abs=1e-6)  # on the cone, not the box corner
    assert q[0] == pytest.approx(q[1])  # direction of tilt kept
    assert q[2] == pytest.approx(30 * DEG) and q[3] == 32.0
    inside = np.array([10 * DEG, -5 * DEG, 3 * DEG, 7.0])
    assert np.allclose(hc.clamp(inside), inside)
    with pytest.raises(ValueError, match="4 finite numbers"):
        hc.clamp([0, 0, math.nan, 1])


def test_hand_controller_pose_round_trip():
    hc = HandController()
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = hc.clamp(np.array([*rng.uniform(-0.4, 0.4, 2), rng.uniform(-0.5, 0.5), rng.uniform(0, 32)]))
        T = hc.centre_from_grip(q)
        assert np.allclose(hc.from_pose(T), q, atol=1e-9)
        # the grip's tilt from the device axis is what the cone bounds
        assert math.acos(T[2, 2]) == pytest.approx(hc.tilt(q), abs=1e-9)


def test_scripts_stay_in_the_hand_controller_and_end_still():
    hc = HandController()
    for name in SCRIPTS:
        s = script(name, contact_mm=16.0)
        ts = np.arange(0, s.duration_s, 0.01)
        qs = np.array([s(t) for t in ts])
        assert np.allclose([hc.clamp(q) for q in qs], qs), name
        still = qs[ts > s.duration_s - s.hold_s + 0.01]
        assert np.ptp(still, axis=0).max() < 1e-9, name
    with pytest.raises(ValueError, match="unknown master script"):
        script("liver", 16.0)


# --- servos --------------------------------------------------------------------------------
def test_servo_params_follow_the_thesis_gains():
    kp = [p.kp for p in SERVOS]
    assert kp[0] == pytest.approx(1.4 / DEG) and kp[2] == pytest.approx(0.3 / DEG) and kp[3] == 0.8
    assert [p.kv for p in SERVOS][1] == pytest.approx(0.06 / DEG)
    # 10 V output equals Table 2-1's motor torque x gear ratio (N mm) / 24 N
    assert THESIS_SERVOS["yaw"].gain * 10 == pytest.approx(88.5 * 111)
    assert THESIS_SERVOS["palpation"].gain * 10 == pytest.approx(24.0)
    for p in SERVOS:
        assert p.damping_ratio() == pytest.approx(0.7)


def test_servo_step_settles_with_friction_sized_error():
    servo = wrist_servo()
    target = np.array([1 * DEG, -1 * DEG, 2 * DEG, 0.5])
    for _ in range(1500):
        servo.step(target)
    err = np.abs(servo.q - target)
    # steady-state error no larger than the Coulomb friction over the proportional gain
    bound = np.array([p.coulomb / (p.gain * p.kp) for p in SERVOS])
    assert np.all(err <= bound * 1.01 + 1e-12)
    assert np.all(np.abs(servo.v) < 1e-6)


def test_servo_under_load_has_the_pd_compliance():
    servo = wrist_servo()
    load = np.array([0, 0, 0, 1.0])  # 1 N pushing the probe back
    for _ in range(2000):
        servo.step(np.zeros(4), load)
    p = THESIS_SERVOS["palpation"]
    # the P term balances the load, give or take the Coulomb friction that stopped the joint
    assert -(1.0 + p.coulomb) / (p.gain * p.kp) <= servo.q[3] <= -(1.0 - p.coulomb) / (p.gain * p.kp)


# --- contact and sensor ----------------------------------------------------------------------
def test_scalp_indentation_on_a_sphere_through_the_entry_point():
    sc = ScalpContact(np.zeros(3), np.array([0, 0, 1.0]), radius_mm=80.0)
    assert sc.indentation(np.zeros(3)) == pytest.approx(0.0)
    assert sc.indentation(np.array([0, 0, 3.0])) == pytest.approx(3.0)
    assert sc.indentation(np.array([0, 0, -2.0])) == pytest.approx(-2.0)
    # tilted by 20 deg about the entry point, 3 mm along the axis: R - |s u - R n|
    s, th = 3.0, 20 * DEG
    tip = s * np.array([math.sin(th), 0, math.cos(th)])
    assert sc.indentation(tip) == pytest.approx(80 - math.sqrt(80**2 - 2 * 80 * s * math.cos(th) + s**2))
    assert sc.force(-1.0) == 0.0
    assert sc.force(2.0) == pytest.approx(0.5 * 2 + 0.02 * 8)
    assert sc.force(2.0, 10.0) > sc.force(2.0, -10.0) == sc.force(2.0)
    assert sc.force(sc.depth_for_force(3.0)) == pytest.approx(3.0, abs=1e-6)


def test_force_sensor_first_order_1hz_and_noise_bound():
    fs = ForceSensor(noise_n=0.0, cutoff_hz=1.0, dt=1e-3)
    tau = 1 / (2 * math.pi)
    out = [fs.sample(1.0) for _ in range(int(round(tau / 1e-3)))]
    assert out[-1] == pytest.approx(1 - math.exp(-1), abs=0.01)  # 63 % after one time constant
    noisy = ForceSensor(noise_n=0.1, seed=1)
    raw = []
    for _ in range(5000):
        noisy.sample(2.0)
        raw.append(noisy.raw)
    assert max(abs(r - 2.0) for r in raw) <= 0.1
    assert abs(noisy.filtered - 2.0) < 0.02  # the 1 Hz filter removes most of it


def test_virtual_surface_as_sec_3_7():
    vs = VirtualSurface(5.0, 0.06)
    assert vs.force(9.0, 10.0, 10.0) == 0.0  # alpha = 0 outside
    assert vs.force(11.0, 0.0, 10.0) == pytest.approx(5.0)
    assert vs.force(11.0, 10.0, 10.0) == pytest.approx(5.6)  # beta = 1 moving in
    assert vs.force(11.0, -10.0, 10.0) == pytest.approx(5.0)  # beta = 0 moving out
    with pytest.raises(ValueError, match="stable maxima"):
        VirtualSurface(8.0, 0.06)


# --- link ------------------------------------------------------------------------------------
def test_packet_round_trip_and_garbage():
    p = Packet(COMMAND, 42, 1.25, (1.0, -2.0, 3.5))
    assert Packet.decode(p.encode()) == p
    assert Packet.decode(b"hello") is None
    assert Packet.decode(p.encode()[:-1]) is None


def test_impairment_delay_jitter_loss():
    up, down = LinkImpairment.from_round_trip(200, 20, 0.05, seed=2)
    assert up.delay_s == down.delay_s == pytest.approx(0.1)
    times = [up.schedule(1.0) for _ in range(20000)]
    kept = [t for t in times if t is not None]
    assert 1 - len(kept) / len(times) == pytest.approx(0.05, abs=0.01)
    assert min(kept) >= 1.1 and max(kept) <= 1.11
    with pytest.raises(ValueError, match="delay-ms"):
        LinkImpairment.from_round_trip(-5)
    with pytest.raises(ValueError, match="loss"):
        LinkImpairment.from_round_trip(10, 0, 1.5)


def test_simlink_delivers_late_and_receiver_drops_stale():
    link = SimLink(LinkImpairment(0.05, 0.0, 0.0), LinkImpairment())
    link.send(0, Packet(COMMAND, 1, 0.0, (1.0,)), 0.0)
    assert link.receive(1, 0.049) == []
    got = link.receive(1, 0.05)
    assert [p.seq for p in got] == [1]
    r = Receiver()
    assert r.accept(Packet(COMMAND, 5, 0.0, ()), 0.0)
    assert not r.accept(Packet(COMMAND, 4, 0.0, ()), 0.1)  # older: stale
    assert r.stale == 1 and r.latest[COMMAND].seq == 5


def test_hand_controller_from_grip_tip():
    hc = HandController()
    q = np.array([12 * DEG, -7 * DEG, 4 * DEG, 9.0])
    tip = hc.centre_from_grip(q)[:3, 3]
    assert np.allclose(hc.from_tip(tip, roll=4 * DEG), q, atol=1e-9)
    # a tip outside the cone is brought back onto it, keeping its direction of tilt
    far = hc.from_tip(np.array([100.0, 0.0, 20.0]))
    assert hc.tilt(far) == pytest.approx(35 * DEG, abs=1e-6) and far[0] == pytest.approx(0.0)
    with pytest.raises(ValueError, match="centre of motion"):
        hc.from_tip(np.zeros(3))
